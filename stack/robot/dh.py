"""The paper's D-H table (Zhang & Zheng 2022, Table 1) in Craig's modified convention.

Frame i is reached from frame i-1 by ``RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i)``.
This table is the single source of the arm's kinematics: the URDF is generated from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class DHRow:
    """One row of a modified D-H table."""

    alpha: float
    """Twist alpha_{i-1} about the previous x axis [rad]."""
    a: float
    """Length a_{i-1} along the previous x axis [m]."""
    d: float
    """Offset d_i along the new z axis [m]."""
    limit: float
    """Symmetric position limit |theta_i| <= limit [rad]."""


DH_TABLE: tuple[DHRow, ...] = (
    DHRow(alpha=0.0, a=0.0, d=0.0, limit=np.deg2rad(170.0)),
    DHRow(alpha=np.deg2rad(-90.0), a=0.340, d=0.0, limit=np.deg2rad(120.0)),
    DHRow(alpha=0.0, a=0.440, d=0.0, limit=np.deg2rad(170.0)),
    DHRow(alpha=np.deg2rad(-90.0), a=0.440, d=0.260, limit=np.deg2rad(120.0)),
    DHRow(alpha=np.deg2rad(90.0), a=0.126, d=0.0, limit=np.deg2rad(170.0)),
    DHRow(alpha=np.deg2rad(-90.0), a=0.0, d=0.0, limit=np.deg2rad(175.0)),
)

JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 7))

JOINT_LIMITS: NDArray[np.float64] = np.array([row.limit for row in DH_TABLE])
"""Symmetric joint position limits [rad], shape (6,)."""


def rot_x(angle: float) -> NDArray[np.float64]:
    """Homogeneous rotation about x by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_z(angle: float) -> NDArray[np.float64]:
    """Homogeneous rotation about z by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def translation(x: float, y: float, z: float) -> NDArray[np.float64]:
    """Homogeneous translation by (x, y, z) [m]."""
    transform = np.eye(4)
    transform[:3, 3] = (x, y, z)
    return transform


def dh_link_transform(row: DHRow, theta: float) -> NDArray[np.float64]:
    """Transform from frame i-1 to frame i: RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    return rot_x(row.alpha) @ translation(row.a, 0, 0) @ rot_z(theta) @ translation(0, 0, row.d)


def dh_forward_kinematics(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pose of D-H frame 6 (the flange) in frame 0, a 4x4 matrix; ``q``: (6,) [rad]."""
    transform = np.eye(4)
    for row, theta in zip(DH_TABLE, np.asarray(q, dtype=float), strict=True):
        transform = transform @ dh_link_transform(row, float(theta))
    return transform
