"""Typed configuration of the differential IK."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from stack.ik_qp.exceptions import InvalidConfig
from stack.robot.dh import JOINT_NAMES
from stack.robot.scene import WORKSPACE, Workspace
from stack.robot.urdf import ARM_URDF


@dataclass(frozen=True)
class IkConfig:
    """Settings of one :class:`~stack.ik_qp.solve_ik.IkSolver`."""

    dt: float = 0.05
    """Control period [s]; joint velocity limits times ``dt`` bound each step's joint motion."""
    max_step: float = 0.03
    """Longest Cartesian step of the TCP per control step [m]; longer requests are shortened."""
    max_rotation_step: float = 0.1
    """Largest orientation correction asked for in one step [rad]."""
    orientation_weight: float = 1.0
    """Weight of the gripper-pointing-down task relative to the position task [m^2/rad^2]."""
    damping: float = 1e-4
    """Weight lambda of the damping term lambda * |dq|^2 [m^2/rad^2]; keeps steps small near singularities."""
    limit_margin: float = 0.02
    """Distance kept from each D-H joint limit [rad]."""
    tool_axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    """World direction the TCP frame's z axis (the tool axis) should point to; down by default."""
    workspace: Workspace | None = WORKSPACE
    """Box the TCP target is kept in, world frame [m]; ``None`` lets targets go anywhere."""
    backend: str = "osqp"
    """QP backend by registry name (see ``stack.ik_qp.backends.BACKENDS``): osqp, daqp, proxqp, ..."""
    tolerance: float = 1e-9
    """Tolerance of the iterative backends: OSQP's eps_abs and eps_rel (then polished), ProxQP's eps_abs."""
    urdf: Path = ARM_URDF
    """URDF of the arm; its root link is the world frame."""
    frame: str = "tcp"
    """Frame of the URDF that the IK moves."""
    arm_joints: tuple[str, ...] = JOINT_NAMES
    """Joints the IK moves, in the order of ``q``; every other joint (the fingers) is locked."""

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "max_step": self.max_step > 0,
            "max_rotation_step": self.max_rotation_step > 0,
            "orientation_weight": self.orientation_weight >= 0,
            "damping": self.damping > 0,
            "limit_margin": self.limit_margin >= 0,
            "tolerance": self.tolerance > 0,
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(getattr(self, name))):
                value = getattr(self, name)
                raise InvalidConfig(
                    f"IkConfig.{name} = {value!r} is out of range; all are finite, "
                    "dt, max_step, max_rotation_step, damping and tolerance > 0, "
                    "orientation_weight and limit_margin >= 0"
                )
        axis = self.tool_axis
        if len(axis) != 3 or not all(math.isfinite(a) for a in axis) or sum(a * a for a in axis) < 1e-12:
            raise InvalidConfig(f"IkConfig.tool_axis = {axis!r} must be a finite, non-zero 3-vector")
