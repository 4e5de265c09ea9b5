"""The arm model: the paper's D-H table, the URDF built from it, and where the arm stands."""

from stack.robot.dh import DH_TABLE, JOINT_NAMES, DHRow, dh_forward_kinematics
from stack.robot.exceptions import RobotModelError
from stack.robot.scene import BASE_POSITION, WORKSPACE, Workspace

__all__ = [
    "BASE_POSITION",
    "DH_TABLE",
    "JOINT_NAMES",
    "WORKSPACE",
    "DHRow",
    "RobotModelError",
    "Workspace",
    "dh_forward_kinematics",
]
