"""Find the target cube in a colour frame and place its centre in the world from depth.

Steps: HSV threshold (``TargetConfig``) -> largest connected region -> deproject its pixels with
their depth -> drop depth outliers -> estimate the centre:

- ``top_face`` (camera above the cube): the points within ``top_face_tolerance`` of the highest
  one lie on the top face; their mean is the top-face centre, and the cube centre is half an edge
  below it. This needs the cube resting upright (faces aligned with world z), any yaw.
- ``surface`` (top face not visible, or too few of its pixels): the mean visible surface point
  moved half an edge further along the mean viewing ray; coarser.

A frame where the target is not seen gives a ``Detection`` with ``estimate=None`` and the reason,
never an exception; malformed inputs raise ``PerceptionError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.perception.camera_model import CameraModel
from stack.perception.config import TargetConfig
from stack.perception.exceptions import PerceptionError
from stack.perception.observation import check_color, check_depth

_HSV_CODES = {"rgb": cv2.COLOR_RGB2HSV, "bgr": cv2.COLOR_BGR2HSV}


def world_from_base(base_position: ArrayLike | None = None) -> NDArray[np.float64]:
    """(4, 4) pose of the robot base (D-H frame 0) in the world.

    The URDF's fixed ``mount`` joint places the base at ``stack.robot.scene.BASE_POSITION`` with
    identity rotation; ``base_position`` (3,) [m] overrides it.
    """
    if base_position is None:
        from stack.robot import scene  # read at call time: the mount may move

        base_position = scene.BASE_POSITION
    pose = np.eye(4)
    pose[:3, 3] = np.asarray(base_position, dtype=np.float64)
    return pose


@dataclass(frozen=True, eq=False)
class TargetEstimate:
    """Where the target is."""

    position_world: NDArray[np.float64]
    """Centre of the cube in the world (3,) [m]."""
    pixel: NDArray[np.float64]
    """Centroid (u, v) of the target's image region (2,) [px]."""
    area_px: int
    """Pixels in the target's image region."""
    confidence: float
    """0..1: the share of region pixels with a depth reading times the region's area relative to one
    unoccluded face at that distance (capped at 1); low when occluded, cut by the border or far."""
    method: str
    """``top_face`` or ``surface``, see the module docstring."""

    def position_in(self, frame_from_world: ArrayLike) -> NDArray[np.float64]:
        """The centre (3,) [m] in another frame, given the (4, 4) transform from the world to it."""
        transform = np.asarray(frame_from_world, dtype=np.float64)
        if transform.shape != (4, 4):
            raise PerceptionError(f"frame_from_world must be a 4x4 transform, got shape {transform.shape}")
        result: NDArray[np.float64] = transform[:3, :3] @ self.position_world + transform[:3, 3]
        return result

    def position_base(self, base_position: ArrayLike | None = None) -> NDArray[np.float64]:
        """The centre (3,) [m] in the robot's base frame (D-H frame 0), see ``world_from_base``."""
        return self.position_in(np.linalg.inv(world_from_base(base_position)))


@dataclass(frozen=True, eq=False)
class Detection:
    """The result of one frame: an estimate, or None with the reason."""

    estimate: TargetEstimate | None
    """The target, or None when it is not seen."""
    reason: str
    """Why there is no estimate; empty when there is one."""
    mask: NDArray[np.uint8]
    """(H, W) colour-threshold mask, 255 where a pixel has the target colour (for overlays)."""

    @property
    def found(self) -> bool:
        """Whether there is an estimate."""
        return self.estimate is not None


class TargetLocalizer:
    """Segments the target by colour and estimates its centre from a depth frame and a ``CameraModel``."""

    def __init__(self, config: TargetConfig | None = None) -> None:
        self.config = config if config is not None else TargetConfig()
        c = self.config
        self._bounds = [
            (np.array([lo, c.saturation_min, c.value_min], np.uint8), np.array([hi, 255, 255], np.uint8))
            for lo, hi in c.hue_ranges
        ]

    def segment(self, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Colour mask (H, W) uint8 of ``rgb`` (H, W, 3) uint8: 255 where the pixel has the target colour."""
        hsv = cv2.cvtColor(check_color(rgb), _HSV_CODES[self.config.color_order])
        mask = cv2.inRange(hsv, *self._bounds[0])
        for low, high in self._bounds[1:]:
            mask = cv2.bitwise_or(mask, cv2.inRange(hsv, low, high))
        return cast(NDArray[np.uint8], mask)

    def locate(
        self, rgb: NDArray[np.uint8], depth: NDArray[np.floating], camera: CameraModel
    ) -> TargetEstimate | None:
        """The target's estimate, or None when not seen (``detect`` says why)."""
        return self.detect(rgb, depth, camera).estimate

    def detect(self, rgb: NDArray[np.uint8], depth: NDArray[np.floating], camera: CameraModel) -> Detection:
        """Find the target in ``rgb`` (H, W, 3) uint8 with ``depth`` (H, W) float z-depth [m].

        ``camera`` must image H x W pixels (use ``camera.scaled(W, H)`` for a resized frame).

        Raises:
            PerceptionError: for frames of the wrong type, shape or dtype, a camera that is not a
                ``stack.perception.CameraModel``, or a mismatched camera.

        """
        if not isinstance(camera, CameraModel):
            kind = type(camera)
            raise PerceptionError(
                f"camera must be a stack.perception.CameraModel, got {kind.__module__}.{kind.__qualname__}; "
                "build one from its intrinsics and OpenCV-convention pose: CameraModel(c.width, c.height, "
                "c.fx, c.fy, c.cx, c.cy, c.world_from_camera) (the simulator's driver.camera() is one such c)"
            )
        rgb = check_color(rgb)
        depth = check_depth(depth, rgb.shape[:2])
        if (camera.width, camera.height) != (rgb.shape[1], rgb.shape[0]):
            raise PerceptionError(
                f"the camera images {camera.width} x {camera.height} px but the frame is {rgb.shape[1]} x "
                f"{rgb.shape[0]}; pass camera.scaled({rgb.shape[1]}, {rgb.shape[0]})"
            )
        c = self.config
        mask = self.segment(rgb)
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count < 2:
            return Detection(
                None,
                f"no pixel has the target colour (hue in {list(c.hue_ranges)}, saturation >= "
                f"{c.saturation_min}, value >= {c.value_min}); check TargetConfig against the object",
                mask,
            )
        label = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x0, y0, w, h, area = (int(v) for v in stats[label])
        if area < c.min_area_px:
            return Detection(
                None,
                f"the largest target-coloured region has {area} px, fewer than min_area_px={c.min_area_px}: "
                "the target is too small in the image, occluded or out of view",
                mask,
            )
        rows, cols = np.nonzero(labels[y0 : y0 + h, x0 : x0 + w] == label)
        rows += y0
        cols += x0
        d = depth[rows, cols].astype(np.float64)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d) & (d > 0.0)
        n_valid = int(np.count_nonzero(valid))
        if n_valid == 0:
            return Detection(
                None, f"none of the target's {area} px has a depth reading (all 0, inf or NaN)", mask
            )
        d, u, v = d[valid], cols[valid].astype(np.float64), rows[valid].astype(np.float64)
        # Pixels at the silhouette can carry the depth of what lies behind the cube; the visible
        # surface spans at most the cube's diagonal in depth.
        keep = np.abs(d - np.median(d)) <= c.object_size * math.sqrt(3.0)
        d, u, v = d[keep], u[keep], v[keep]
        points = camera.deproject_unchecked(u, v, d)

        half = 0.5 * c.object_size
        heights = points[:, 2]
        top_height = float(np.quantile(heights, 0.95))
        top = heights >= top_height - c.top_face_tolerance
        if np.count_nonzero(top) >= c.min_top_face_px and self._top_face_visible(
            camera, points[top], top_height
        ):
            centre = points[top].mean(axis=0)
            centre[2] -= half
            method = "top_face"
        else:
            ray = camera.rays(u, v).mean(axis=0)
            centre = points.mean(axis=0) + half * ray / np.linalg.norm(ray)
            method = "surface"

        z_centre = float(camera.to_camera(centre)[0, 2])
        face_area = (c.object_size * math.sqrt(camera.fx * camera.fy) / max(z_centre, 1e-6)) ** 2
        confidence = (n_valid / area) * min(1.0, area / face_area)
        estimate = TargetEstimate(
            position_world=centre,
            pixel=np.array(centroids[label], dtype=np.float64),
            area_px=area,
            confidence=float(confidence),
            method=method,
        )
        return Detection(estimate, "", mask)

    def _top_face_visible(
        self, camera: CameraModel, top_points: NDArray[np.float64], top_height: float
    ) -> bool:
        """Whether the top face spans at least a pixel across in the image.

        Seen edge-on (camera near the top face's height) the highest points are the upper rims of
        the side faces, not a top face; the face's height in the image,
        ``size * sin(elevation) * f / distance`` [px], tells the two apart.
        """
        offset = top_points.mean(axis=0) - camera.position
        distance_sq = float(offset @ offset)
        rise = float(camera.position[2]) - top_height
        rows = self.config.object_size * rise * math.sqrt(camera.fx * camera.fy) / distance_sq
        return rows >= 1.0
