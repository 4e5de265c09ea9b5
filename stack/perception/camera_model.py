"""A pinhole camera in the OpenCV convention, placed in the world.

Camera frame: x right, y down, z forward along the optical axis. Pixel (u, v) is column u, row v,
with pixel centres at integer coordinates (the centre of the top-left pixel is (0, 0)), so

    u = fx * x / z + cx,    v = fy * y / z + cy,

and a symmetric frustum of ``width`` x ``height`` pixels has ``cx = width / 2 - 0.5``,
``cy = height / 2 - 0.5``. Depth is the z-depth along the optical axis [m] (what a z-buffer
linearises to), not the distance along the ray.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.perception.exceptions import PerceptionError

OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Axis change between an OpenGL camera (x right, y up, looking along -z) and the OpenCV one;
it is its own inverse: ``world_from_cv = world_from_gl @ OPENCV_FROM_OPENGL``."""


def _as_points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise PerceptionError(f"{name} must have shape (n, 3) or (3,) [m], got {np.shape(points)}")
    if not np.all(np.isfinite(p)):
        raise PerceptionError(f"{name} contains NaN or inf; pass finite positions [m]")
    return p


def _check_pose(world_from_camera: ArrayLike) -> NDArray[np.float64]:
    pose = np.array(world_from_camera, dtype=np.float64)
    if pose.shape != (4, 4):
        raise PerceptionError(
            f"world_from_camera must be a 4x4 homogeneous transform, got shape {pose.shape}"
        )
    if not np.all(np.isfinite(pose)):
        raise PerceptionError("world_from_camera contains NaN or inf; pass the camera pose in the world")
    rotation = pose[:3, :3]
    if not np.allclose(pose[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9) or not np.allclose(
        rotation.T @ rotation, np.eye(3), atol=1e-6
    ):
        raise PerceptionError(
            "world_from_camera is not a rigid transform (its rotation is not orthonormal or its last row is "
            "not [0, 0, 0, 1]); build it from a rotation matrix and a translation"
        )
    if np.linalg.det(rotation) < 0.0:
        raise PerceptionError(
            "world_from_camera has a mirrored rotation (det -1); an OpenGL pose must be converted with "
            "CameraModel.from_opengl, which flips y and z together"
        )
    pose.setflags(write=False)
    return pose


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera: intrinsics [px] and pose ``world_from_camera`` (4, 4) in the OpenCV convention."""

    width: int
    """Image width [px]."""
    height: int
    """Image height [px]."""
    fx: float
    """Focal length along u [px]."""
    fy: float
    """Focal length along v [px]."""
    cx: float
    """Principal point column [px], pixel centres at integers."""
    cy: float
    """Principal point row [px], pixel centres at integers."""
    world_from_camera: NDArray[np.float64]
    """(4, 4) transform taking camera-frame points (x right, y down, z forward) to the world [m]."""
    _camera_from_world: NDArray[np.float64] = dataclasses.field(init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            width, height = operator.index(self.width), operator.index(self.height)
        except TypeError:
            width = height = 0
        if width < 1 or height < 1:
            raise PerceptionError(
                f"width and height must be positive ints [px], got {self.width!r}, {self.height!r}"
            )
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", height)
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            if not math.isfinite(number):
                raise PerceptionError(f"{name} must be a finite number [px], got {value!r}")
            object.__setattr__(self, name, number)
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise PerceptionError(f"focal lengths must be positive [px], got fx={self.fx}, fy={self.fy}")
        object.__setattr__(self, "world_from_camera", _check_pose(self.world_from_camera))
        camera_from_world = np.linalg.inv(self.world_from_camera)
        camera_from_world.setflags(write=False)
        object.__setattr__(self, "_camera_from_world", camera_from_world)

    # Construction -------------------------------------------------------------------------------

    @classmethod
    def from_fov(cls, width: int, height: int, fovy: float, world_from_camera: ArrayLike) -> CameraModel:
        """A centred camera with square pixels and vertical field of view ``fovy`` [rad]."""
        if not (math.isfinite(fovy) and 0.0 < fovy < math.pi):
            raise PerceptionError(
                f"fovy must lie in (0, pi) [rad], got {fovy!r}; convert degrees with math.radians"
            )
        f = 0.5 * height / math.tan(0.5 * fovy)
        return cls(width, height, f, f, 0.5 * width - 0.5, 0.5 * height - 0.5, np.asarray(world_from_camera))

    @classmethod
    def from_opengl(
        cls, width: int, height: int, fovy: float, world_from_camera_gl: ArrayLike
    ) -> CameraModel:
        """The camera of an OpenGL renderer with a symmetric frustum.

        ``fovy`` is the vertical field of view [rad]; ``world_from_camera_gl`` (4, 4) is the OpenGL
        camera pose (looking along its -z, y up). The renderer's image
        must be flipped to top row first (``glReadPixels`` returns the bottom row first) and its depth
        buffer linearised to z-depth [m].
        """
        return cls.from_fov(
            width, height, fovy, np.asarray(world_from_camera_gl, dtype=float) @ OPENCV_FROM_OPENGL
        )

    @classmethod
    def look_at(
        cls,
        eye: ArrayLike,
        target: ArrayLike,
        width: int,
        height: int,
        fovy: float,
        up: ArrayLike = (0.0, 0.0, 1.0),
    ) -> CameraModel:
        """A camera at ``eye`` (3,) [m] looking at ``target`` (3,) [m], image top towards ``up`` (3,)."""
        eye_p = _as_points(eye, "eye")[0]
        forward = _as_points(target, "target")[0] - eye_p
        if np.linalg.norm(forward) < 1e-9:
            raise PerceptionError("look_at needs eye and target apart")
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, _as_points(up, "up")[0])
        if np.linalg.norm(x) < 1e-9:
            raise PerceptionError("look_at: the viewing direction is parallel to up; pass another up vector")
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack((x, np.cross(z, x), z))
        pose[:3, 3] = eye_p
        return cls.from_fov(width, height, fovy, pose)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera imaging ``width`` x ``height`` pixels (a resized frame of the same view)."""
        if width < 1 or height < 1:
            raise PerceptionError(f"scaled() needs a positive size [px], got {width} x {height}")
        sx, sy = width / self.width, height / self.height
        # Pixel edges scale, pixel centres sit half a pixel inside them.
        return CameraModel(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.world_from_camera,
        )

    def with_pose(self, world_from_camera: ArrayLike) -> CameraModel:
        """The same intrinsics at another pose (a camera that moves, such as one on the wrist)."""
        return dataclasses.replace(self, world_from_camera=np.asarray(world_from_camera))

    # Geometry -----------------------------------------------------------------------------------

    @property
    def intrinsic_matrix(self) -> NDArray[np.float64]:
        """K (3, 3) [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def camera_from_world(self) -> NDArray[np.float64]:
        """(4, 4) inverse of ``world_from_camera``."""
        return self._camera_from_world

    @property
    def position(self) -> NDArray[np.float64]:
        """Optical centre in the world (3,) [m]."""
        return np.array(self.world_from_camera[:3, 3])

    def to_camera(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """World points (n, 3) or (3,) [m] in the camera frame, shape (n, 3) [m]."""
        p = _as_points(points_world, "points_world")
        return p @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]

    def project_with_depth(self, points_world: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixels (n, 2) as (u, v) [px] and z-depths (n,) [m] of world points (n, 3) or (3,) [m].

        Points at or behind the optical centre (z <= 0) get NaN pixels.
        """
        pc = self.to_camera(points_world)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack((self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy))
        uv[z <= 0.0] = np.nan
        return uv, z

    def project(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """Pixels (n, 2) as (u, v) [px] of world points (n, 3) or (3,) [m]; NaN behind the camera."""
        return self.project_with_depth(points_world)[0]

    def deproject(self, u: ArrayLike, v: ArrayLike, depth: ArrayLike) -> NDArray[np.float64]:
        """World points (..., 3) [m] seen at pixels (u, v) [px] with z-depth ``depth`` [m].

        ``u``, ``v`` and ``depth`` are scalars or arrays of one shape; depth must be finite and > 0.
        """
        u_a, v_a, d_a = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (u, v, depth)))
        if not (np.all(np.isfinite(u_a)) and np.all(np.isfinite(v_a))):
            raise PerceptionError("deproject: pixel coordinates contain NaN or inf")
        if not np.all(np.isfinite(d_a) & (d_a > 0.0)):
            raise PerceptionError(
                "deproject: depth must be finite and > 0 [m]; "
                "drop pixels without a reading (0, inf, NaN) first"
            )
        return self.deproject_unchecked(u_a, v_a, d_a)

    def deproject_unchecked(
        self, u: NDArray[np.float64], v: NDArray[np.float64], depth: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``deproject`` without input checks, for arrays already known to be valid (hot loops)."""
        pc = np.stack(((u - self.cx) / self.fx * depth, (v - self.cy) / self.fy * depth, depth), axis=-1)
        result: NDArray[np.float64] = pc @ self.world_from_camera[:3, :3].T + self.world_from_camera[:3, 3]
        return result

    def rays(self, u: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
        """Unit viewing directions (..., 3) in the world through pixels (u, v) [px]."""
        u_a, v_a = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
        d = np.stack(((u_a - self.cx) / self.fx, (v_a - self.cy) / self.fy, np.ones_like(u_a)), axis=-1)
        d = d @ self.world_from_camera[:3, :3].T
        result: NDArray[np.float64] = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return result
