"""Generate the arm's URDF from the D-H table, and load robot files with clear errors.

``python -m stack.robot.urdf`` rewrites ``robot/urdf/arm.urdf`` and ``robot/urdf/scene.urdf``;
``--check`` exits non-zero when the committed files differ from what the table gives.
"""

from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.robot import scene
from stack.robot.dh import DH_TABLE, JOINT_NAMES
from stack.robot.exceptions import RobotModelError

URDF_DIR = Path(__file__).resolve().parents[2] / "robot" / "urdf"
ARM_URDF = URDF_DIR / "arm.urdf"
SCENE_URDF = URDF_DIR / "scene.urdf"

JOINT_VELOCITY_LIMITS = (2.0, 2.0, 2.5, 3.5, 3.5, 4.5)
"""Joint speed limits [rad/s], in the range of a KUKA KR arm of this size."""
JOINT_EFFORT_LIMITS = (800.0, 800.0, 400.0, 120.0, 120.0, 60.0)
"""Joint torque limits [N m]."""
LINK_RADII = (0.12, 0.09, 0.075, 0.06, 0.05, 0.045)
"""Radius of each link's housing [m], shrinking toward the wrist."""
DENSITY = 2000.0
"""Effective density of the hollow links [kg/m^3]."""

FINGER_TRAVEL = 0.045
"""Each finger's opening from the centre line [m]; 0 is closed, 0.045 a 9 cm gap."""
FINGER_EFFORT = 60.0
"""Finger force limit [N]."""
FINGER_VELOCITY = 0.15
"""Finger speed limit [m/s]."""
PALM_THICKNESS = 0.03
"""Palm height along the flange z axis [m]."""
FINGER_LENGTH = 0.06
"""Finger length along the flange z axis [m]."""
FINGER_SIZE = (0.025, 0.015)
"""Finger cross-section (x, y) [m]."""
TCP_OFFSET = PALM_THICKNESS + FINGER_LENGTH - 0.015
"""Distance from the flange to the tool centre point, between the fingertips [m]."""
WRIST_CAMERA_OFFSET = (0.07, 0.0, 0.05)
"""Wrist camera position in the flange frame [m]: on a bracket beside the palm, below it, so the
palm stays out of its view and the gap between the fingers lies open to it."""
WRIST_CAMERA_AIM = 0.4
"""Distance beyond the TCP along the tool axis that the wrist camera's optical axis passes through [m]."""
WRIST_CAMERA_PITCH = -math.atan2(
    WRIST_CAMERA_OFFSET[0], TCP_OFFSET + WRIST_CAMERA_AIM - WRIST_CAMERA_OFFSET[2]
)
"""Tilt of the wrist camera about the flange y axis [rad]: its z axis (the optical axis) leans from
the tool axis towards it, so a target the TCP moves onto stays in view down to the grasp."""

GREY = (0.62, 0.64, 0.66, 1.0)
ORANGE = (0.95, 0.45, 0.05, 1.0)
DARK = (0.15, 0.15, 0.17, 1.0)


@dataclass(frozen=True)
class Piece:
    """A solid piece of a link: a box or a z-aligned cylinder placed by ``origin``."""

    kind: str
    size: tuple[float, ...]
    """Box: (x, y, z) [m]; cylinder: (radius, length) [m]."""
    origin: NDArray[np.float64]
    """Pose of the piece in the link frame, 4x4."""
    color: tuple[float, float, float, float]

    @property
    def volume(self) -> float:
        if self.kind == "box":
            return float(np.prod(self.size))
        radius, length = self.size
        return float(np.pi * radius**2 * length)

    def inertia_about_centre(self, mass: float) -> NDArray[np.float64]:
        """Inertia tensor about the piece's centre, in the piece frame [kg m^2]."""
        if self.kind == "box":
            x, y, z = self.size
            return mass / 12.0 * np.diag([y**2 + z**2, x**2 + z**2, x**2 + y**2])
        radius, length = self.size
        side = mass * (3 * radius**2 + length**2) / 12.0
        return np.diag([side, side, mass * radius**2 / 2.0])


def _frame_towards(start: NDArray[np.float64], end: NDArray[np.float64]) -> NDArray[np.float64]:
    """A pose at the midpoint of start-end whose z axis points from start to end."""
    direction = end - start
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = (start + end) / 2.0
    return pose


def _pose(xyz: tuple[float, float, float]) -> NDArray[np.float64]:
    pose = np.eye(4)
    pose[:3, 3] = xyz
    return pose


def wrist_camera_pose() -> NDArray[np.float64]:
    """The wrist camera's pose (4, 4) in the flange frame, its z axis the optical axis.

    At ``WRIST_CAMERA_OFFSET``, pitched by ``WRIST_CAMERA_PITCH`` about the flange y axis.
    """
    c, s = math.cos(WRIST_CAMERA_PITCH), math.sin(WRIST_CAMERA_PITCH)
    pose = _pose(WRIST_CAMERA_OFFSET)
    pose[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return pose


def _strut(start: NDArray[np.float64], end: NDArray[np.float64], radius: float, color: tuple) -> Piece:
    return Piece("cylinder", (radius, float(np.linalg.norm(end - start))), _frame_towards(start, end), color)


def next_joint_origin(index: int) -> NDArray[np.float64]:
    """Origin of D-H frame index+1 in frame index (index 0..5), at theta = 0 [m]."""
    row = DH_TABLE[index]
    return np.array([row.a, -row.d * np.sin(row.alpha), row.d * np.cos(row.alpha)])


def link_pieces(index: int) -> list[Piece]:
    """Geometry of link ``index`` (1..6) in its D-H frame: a joint housing and struts onward."""
    radius = LINK_RADII[index - 1]
    color = ORANGE if index in (2, 3, 4) else GREY
    pieces = [Piece("cylinder", (radius, 2.2 * radius), np.eye(4), color)]
    if index == 1:
        # Turret: from the base up to the shoulder axis, then out to joint 2.
        pieces = [Piece("cylinder", (radius, 0.18), _pose((0, 0, -0.05)), GREY)]
    if index < 6:
        end = next_joint_origin(index)
        elbow = np.array([end[0], 0.0, 0.0])
        if np.linalg.norm(elbow) > 1e-9:
            pieces.append(_strut(np.zeros(3), elbow, 0.8 * radius, color))
        if np.linalg.norm(end - elbow) > 1e-9:
            pieces.append(_strut(elbow, end, 0.8 * radius, color))
    else:
        pieces = [Piece("cylinder", (radius, 0.03), _pose((0, 0, -0.015)), DARK)]
    return pieces


def base_pieces() -> list[Piece]:
    """The fixed base housing under D-H frame 0, standing on the pedestal."""
    return [Piece("cylinder", (0.16, 0.16), _pose((0, 0, -0.22)), DARK)]


def _rpy(rotation: NDArray[np.float64]) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = float(np.arcsin(-np.clip(rotation[2, 0], -1.0, 1.0)))
    if abs(np.cos(pitch)) > 1e-9:
        roll = float(np.arctan2(rotation[2, 1], rotation[2, 2]))
        yaw = float(np.arctan2(rotation[1, 0], rotation[0, 0]))
    else:
        roll = float(np.arctan2(-rotation[1, 2], rotation[1, 1]))
        yaw = 0.0
    return roll, pitch, yaw


def _fmt(values: tuple[float, ...] | NDArray[np.float64]) -> str:
    return " ".join(repr(float(v)) if abs(float(v)) > 1e-15 else "0" for v in values)


def _origin(parent: ET.Element, pose: NDArray[np.float64]) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(pose[:3, 3]), rpy=_fmt(_rpy(pose[:3, :3])))


def _geometry(parent: ET.Element, piece: Piece) -> None:
    geometry = ET.SubElement(parent, "geometry")
    if piece.kind == "box":
        ET.SubElement(geometry, "box", size=_fmt(piece.size))
    else:
        ET.SubElement(geometry, "cylinder", radius=_fmt(piece.size[:1]), length=_fmt(piece.size[1:]))


def _link(robot: ET.Element, name: str, pieces: list[Piece], mass: float | None = None) -> None:
    """Add a link with visuals, collisions and the combined inertia of its pieces."""
    link = ET.SubElement(robot, "link", name=name)
    if not pieces:
        return
    volumes = np.array([p.volume for p in pieces])
    masses = volumes * DENSITY if mass is None else volumes / volumes.sum() * mass
    total = float(masses.sum())
    com = sum(m * p.origin[:3, 3] for m, p in zip(masses, pieces, strict=True)) / total
    inertia = np.zeros((3, 3))
    for m, p in zip(masses, pieces, strict=True):
        rotation = p.origin[:3, :3]
        offset = p.origin[:3, 3] - com
        inertia += rotation @ p.inertia_about_centre(float(m)) @ rotation.T
        inertia += m * (offset @ offset * np.eye(3) - np.outer(offset, offset))
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_fmt(com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{total:.6g}")
    ET.SubElement(
        inertial,
        "inertia",
        ixx=f"{inertia[0, 0]:.6g}",
        ixy=f"{inertia[0, 1]:.6g}",
        ixz=f"{inertia[0, 2]:.6g}",
        iyy=f"{inertia[1, 1]:.6g}",
        iyz=f"{inertia[1, 2]:.6g}",
        izz=f"{inertia[2, 2]:.6g}",
    )
    for i, piece in enumerate(pieces):
        visual = ET.SubElement(link, "visual", name=f"{name}_visual_{i}")
        _origin(visual, piece.origin)
        _geometry(visual, piece)
        material = ET.SubElement(visual, "material", name=f"{name}_material_{i}")
        ET.SubElement(material, "color", rgba=_fmt(piece.color))
        collision = ET.SubElement(link, "collision", name=f"{name}_collision_{i}")
        _origin(collision, piece.origin)
        _geometry(collision, piece)


def _joint(
    robot: ET.Element,
    name: str,
    kind: str,
    parent: str,
    child: str,
    pose: NDArray[np.float64],
    axis: tuple[float, float, float] | None = None,
    limit: dict[str, float] | None = None,
) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type=kind)
    _origin(joint, pose)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    if axis is not None:
        ET.SubElement(joint, "axis", xyz=_fmt(axis))
    if limit is not None:
        ET.SubElement(joint, "limit", attrib={k: f"{v:.12g}" for k, v in limit.items()})


def _to_text(root: ET.Element, comment: str) -> str:
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    return f'<?xml version="1.0"?>\n<!-- {comment} -->\n{body}\n'


def arm_urdf(base_position: tuple[float, float, float] = scene.BASE_POSITION) -> str:
    """The arm, gripper and wrist camera as URDF text, mounted at ``base_position`` in ``world``."""
    robot = ET.Element("robot", name="dh_arm")
    ET.SubElement(robot, "link", name="world")
    _link(robot, "base_link", base_pieces(), mass=40.0)
    _joint(robot, "mount", "fixed", "world", "base_link", _pose(base_position))
    parent = "base_link"
    for i, (row, name) in enumerate(zip(DH_TABLE, JOINT_NAMES, strict=True), start=1):
        child = f"link_{i}"
        _link(robot, child, link_pieces(i))
        # Modified D-H: RotX(alpha) TransX(a) TransZ(d), then the joint turns about the new z.
        pose = np.eye(4)
        c, s = np.cos(row.alpha), np.sin(row.alpha)
        pose[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
        pose[:3, 3] = (row.a, -row.d * s, row.d * c)
        limit = {
            "lower": -row.limit,
            "upper": row.limit,
            "velocity": JOINT_VELOCITY_LIMITS[i - 1],
            "effort": JOINT_EFFORT_LIMITS[i - 1],
        }
        _joint(robot, name, "revolute", parent, child, pose, axis=(0, 0, 1), limit=limit)
        parent = child
    ET.SubElement(robot, "link", name="flange")
    _joint(robot, "flange_joint", "fixed", "link_6", "flange", np.eye(4))
    palm = Piece("box", (0.08, 0.14, PALM_THICKNESS), _pose((0, 0, PALM_THICKNESS / 2)), DARK)
    _link(robot, "gripper_base", [palm], mass=1.2)
    _joint(robot, "gripper_mount", "fixed", "flange", "gripper_base", np.eye(4))
    fx, fy = FINGER_SIZE
    for side, sign in (("left", 1.0), ("right", -1.0)):
        # The finger frame sits on the centre line; its inner face is at y = +-q.
        finger = Piece("box", (fx, fy, FINGER_LENGTH), _pose((0, sign * fy / 2, FINGER_LENGTH / 2)), GREY)
        _link(robot, f"finger_{side}", [finger], mass=0.1)
        limit = {"lower": 0.0, "upper": FINGER_TRAVEL, "velocity": FINGER_VELOCITY, "effort": FINGER_EFFORT}
        _joint(
            robot,
            f"finger_{side}_joint",
            "prismatic",
            "gripper_base",
            f"finger_{side}",
            _pose((0, 0, PALM_THICKNESS)),
            axis=(0, sign, 0),
            limit=limit,
        )
    ET.SubElement(robot, "link", name="tcp")
    _joint(robot, "tcp_joint", "fixed", "flange", "tcp", _pose((0, 0, TCP_OFFSET)))
    ET.SubElement(robot, "link", name="wrist_camera")
    _joint(robot, "wrist_camera_joint", "fixed", "flange", "wrist_camera", wrist_camera_pose())
    return _to_text(robot, "Generated by `python -m stack.robot.urdf` from the D-H table; do not edit.")


def scene_urdf(base_position: tuple[float, float, float] = scene.BASE_POSITION) -> str:
    """The static scene: floor, table and the pedestal under the arm's base, as URDF text."""
    robot = ET.Element("robot", name="scene")
    ET.SubElement(robot, "link", name="world")
    tx, ty, tz = scene.TABLE_SIZE
    cx, cy = scene.TABLE_CENTER_XY
    wood = (0.55, 0.42, 0.30, 1.0)
    floor_z = scene.FLOOR_Z
    table = [Piece("box", (tx, ty, tz), _pose((cx, cy, -tz / 2)), wood)]
    leg_height = -tz - floor_z
    for sx in (-1, 1):
        for sy in (-1, 1):
            xy = (cx + sx * (tx / 2 - 0.05), cy + sy * (ty / 2 - 0.05))
            table.append(Piece("box", (0.05, 0.05, leg_height), _pose((*xy, floor_z + leg_height / 2)), wood))
    floor = Piece("box", (4.0, 4.0, 0.02), _pose((0.3, 0, floor_z - 0.01)), (0.8, 0.8, 0.8, 1.0))
    _link(robot, "floor", [floor], mass=1000.0)
    # One tree (world -> floor -> table, pedestal): URDF allows a single child of the root.
    _joint(robot, "floor_joint", "fixed", "world", "floor", np.eye(4))
    _link(robot, "table", table, mass=30.0)
    _joint(robot, "table_joint", "fixed", "floor", "table", np.eye(4))
    bx, by, bz = base_position
    pedestal_top = bz - 0.30
    pedestal = Piece(
        "cylinder",
        (scene.PEDESTAL_RADIUS, pedestal_top - floor_z),
        _pose((bx, by, (pedestal_top + floor_z) / 2)),
        DARK,
    )
    _link(robot, "pedestal", [pedestal], mass=200.0)
    _joint(robot, "pedestal_joint", "fixed", "floor", "pedestal", np.eye(4))
    return _to_text(robot, "Generated by `python -m stack.robot.urdf`; do not edit.")


def read_urdf(path: str | Path) -> str:
    """The text of a URDF file, after checking that it exists and is a well-formed robot.

    Raises:
        RobotModelError: naming the file and what is wrong with it.
    """
    path = Path(path)
    if not path.is_file():
        raise RobotModelError(
            f"robot file {path} does not exist; regenerate it with `python -m stack.robot.urdf`"
        )
    text = path.read_text()
    try:
        root = ET.fromstring(text)
    except ET.ParseError as error:
        raise RobotModelError(
            f"robot file {path} is not valid XML ({error}); regenerate it with `python -m stack.robot.urdf`"
        ) from error
    if root.tag != "robot" or root.find("link") is None:
        raise RobotModelError(f"robot file {path} has no <robot> with links; is it a URDF?")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m stack.robot.urdf",
        description="Write robot/urdf/arm.urdf and scene.urdf from the paper's D-H table.",
    )
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if the files differ")
    args = parser.parse_args(argv)
    wanted = {ARM_URDF: arm_urdf(), SCENE_URDF: scene_urdf()}
    stale = [path for path, text in wanted.items() if not path.is_file() or path.read_text() != text]
    if args.check:
        for path in stale:
            print(f"{path} differs from the D-H table; run `python -m stack.robot.urdf`", file=sys.stderr)
        return 1 if stale else 0
    for path, text in wanted.items():
        path.write_text(text)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
