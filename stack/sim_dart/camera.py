"""The pinhole camera model of the simulator's cameras (pure numpy: no dartpy, no OpenGL).

Conventions (OpenCV): camera frame x right, y down, z forward along the optical axis. Pixel
(u, v) is column u, row v, with pixel centres at integer coordinates (the top-left pixel's
centre is (0, 0)), so

    u = fx * x / z + cx,    v = fy * y / z + cy,

and a centred ``width`` x ``height`` camera has ``cx = (width - 1) / 2``, ``cy = (height - 1) / 2``.
Depth images hold the z-depth along the optical axis [m] (not the distance along the ray); the
renderer writes ``far`` where no surface is seen.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.sim_dart.exceptions import SimConfigError

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenGL eye axes from OpenCV camera axes (y and z flipped); its own inverse."""
_GL_FROM_CV.setflags(write=False)


def _points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 3:
        raise SimConfigError(f"{name} must have shape (n, 3) or (3,) [m], got {np.shape(points)}")
    return p


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> NDArray[np.float64]:
    """``world_from_camera`` (4, 4) of a camera at ``eye`` (3,) [m] looking at ``target`` (3,) [m].

    The image's top points towards ``up`` (3,) as far as the viewing direction allows.

    Raises:
        SimConfigError: when eye and target coincide or the view is parallel to ``up``.
    """
    eye_p = np.asarray(eye, dtype=float).reshape(3)
    forward = np.asarray(target, dtype=float).reshape(3) - eye_p
    if np.linalg.norm(forward) < 1e-9:
        raise SimConfigError("look_at needs eye and target apart")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, np.asarray(up, dtype=float).reshape(3))
    if np.linalg.norm(x) < 1e-9:
        raise SimConfigError("look_at: the viewing direction is parallel to up; pass another up vector")
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack((x, np.cross(z, x), z))
    pose[:3, 3] = eye_p
    return pose


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera: intrinsics [px], clip range [m] and pose in the world (OpenCV axes)."""

    width: int
    """Image width [px]."""
    height: int
    """Image height [px]."""
    fx: float
    """Focal length along u [px]."""
    fy: float
    """Focal length along v [px]."""
    cx: float
    """Principal point column [px] (pixel centres at integers)."""
    cy: float
    """Principal point row [px] (pixel centres at integers)."""
    near: float
    """Near clip distance [m]; nearer surfaces are not drawn."""
    far: float
    """Far clip distance [m]; the depth of pixels that see nothing."""
    world_from_camera: NDArray[np.float64]
    """(4, 4) rigid transform taking camera-frame points (x right, y down, z forward) to the world."""

    def __post_init__(self) -> None:
        if int(self.width) < 1 or int(self.height) < 1:
            raise SimConfigError(f"camera size must be positive [px], got {self.width} x {self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if not (self.fx > 0 and self.fy > 0 and math.isfinite(self.fx) and math.isfinite(self.fy)):
            raise SimConfigError(f"focal lengths must be finite and > 0 [px], got {self.fx}, {self.fy}")
        if not 0.0 < self.near < self.far < math.inf:
            raise SimConfigError(f"need 0 < near < far < inf [m], got near={self.near}, far={self.far}")
        pose = np.array(self.world_from_camera, dtype=np.float64)
        rotation = pose[:3, :3] if pose.shape == (4, 4) else np.zeros((3, 3))
        if (
            pose.shape != (4, 4)
            or not np.all(np.isfinite(pose))
            or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) < 0
        ):
            raise SimConfigError(
                "world_from_camera must be a finite 4x4 rigid transform (rotation + translation)"
            )
        pose.setflags(write=False)
        object.__setattr__(self, "world_from_camera", pose)

    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        fov_y: float,
        world_from_camera: ArrayLike,
        near: float = 0.05,
        far: float = 10.0,
    ) -> CameraModel:
        """A centred camera with square pixels and vertical field of view ``fov_y`` [rad]."""
        if not 0.0 < fov_y < math.pi:
            raise SimConfigError(
                f"fov_y must lie in (0, pi) [rad], got {fov_y}; convert degrees with radians()"
            )
        f = 0.5 * height / math.tan(0.5 * fov_y)
        pose = np.asarray(world_from_camera, dtype=float)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0, near, far, pose)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same view imaged on ``width`` x ``height`` pixels."""
        sx, sy = width / self.width, height / self.height
        # Pixel edges scale; pixel centres sit half a pixel inside them.
        return dataclasses.replace(
            self,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def with_pose(self, world_from_camera: ArrayLike) -> CameraModel:
        """The same intrinsics at another pose (4, 4)."""
        return dataclasses.replace(self, world_from_camera=np.asarray(world_from_camera, dtype=float))

    def moved_to(self, world_from_camera: ArrayLike) -> CameraModel:
        """The same intrinsics at a pose (4, 4) read from the simulator's kinematics, unchecked.

        The per-frame path of a camera that moves with the arm: DART's transforms are rigid by
        construction, so the checks of ``with_pose`` (some 30 µs a frame) are skipped; the pose is
        copied and made read-only as there.
        """
        pose = np.array(world_from_camera, dtype=np.float64)
        if pose.shape != (4, 4):
            raise SimConfigError(f"world_from_camera must have shape (4, 4), got {pose.shape}")
        pose.setflags(write=False)
        model = object.__new__(CameraModel)
        model.__dict__.update(self.__dict__, world_from_camera=pose)
        return model

    @property
    def intrinsic_matrix(self) -> NDArray[np.float64]:
        """K (3, 3) [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def camera_from_world(self) -> NDArray[np.float64]:
        """(4, 4) inverse of ``world_from_camera``."""
        rotation = self.world_from_camera[:3, :3]
        inverse = np.eye(4)
        inverse[:3, :3] = rotation.T
        inverse[:3, 3] = -rotation.T @ self.world_from_camera[:3, 3]
        return inverse

    @property
    def position(self) -> NDArray[np.float64]:
        """Optical centre in the world (3,) [m]."""
        return np.array(self.world_from_camera[:3, 3])

    def to_camera(self, points_world: ArrayLike) -> NDArray[np.float64]:
        """World points (n, 3) or (3,) [m] in the camera frame, shape (n, 3) [m]."""
        p = _points(points_world, "points_world")
        rotation, origin = self.world_from_camera[:3, :3], self.world_from_camera[:3, 3]
        result: NDArray[np.float64] = (p - origin) @ rotation
        return result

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
        """World points (..., 3) [m] seen at pixels ``(u, v)`` [px] with z-depth ``depth`` [m].

        ``u``, ``v`` and ``depth`` are scalars or arrays that broadcast together.
        """
        u_a, v_a, d_a = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (u, v, depth)))
        pc = np.stack(((u_a - self.cx) / self.fx * d_a, (v_a - self.cy) / self.fy * d_a, d_a), axis=-1)
        result: NDArray[np.float64] = pc @ self.world_from_camera[:3, :3].T + self.world_from_camera[:3, 3]
        return result

    def deproject_image(self, depth: NDArray[np.float32]) -> NDArray[np.float64]:
        """World points (height, width, 3) [m] of every pixel of a z-depth image (height, width) [m]."""
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        return self.deproject(u, v, depth)

    def gl_projection(self) -> NDArray[np.float64]:
        """OpenGL clip-from-eye matrix (4, 4) for these intrinsics.

        The OpenGL eye frame is this camera's frame with y and z negated; with it, pixel (u, v) of
        the image (after flipping ``glReadPixels``' bottom-up rows) is exactly the pinhole pixel.
        """
        w, h, n, f = self.width, self.height, self.near, self.far
        return np.array(
            [
                [2.0 * self.fx / w, 0.0, 1.0 - (2.0 * self.cx + 1.0) / w, 0.0],
                [0.0, 2.0 * self.fy / h, (2.0 * self.cy + 1.0) / h - 1.0, 0.0],
                [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )

    def gl_view(self) -> NDArray[np.float64]:
        """OpenGL eye-from-world matrix (4, 4): ``diag(1, -1, -1, 1) @ camera_from_world``."""
        result: NDArray[np.float64] = _GL_FROM_CV @ self.camera_from_world
        return result
