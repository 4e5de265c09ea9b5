"""Typed settings of the observation processors and of the target localiser."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from stack.perception.exceptions import PerceptionError

ColorOrder = Literal["rgb", "bgr"]
"""Channel order of colour frames: ``rgb`` (renderers, imageio) or ``bgr`` (``cv2.VideoCapture``)."""

HUE_MAX = 179
"""Largest OpenCV hue of an 8-bit image (hue is degrees / 2)."""


def _check_color_order(color_order: str) -> None:
    if color_order not in ("rgb", "bgr"):
        raise PerceptionError(f"color_order must be 'rgb' or 'bgr', got {color_order!r}")


@dataclass(frozen=True)
class PerceptionConfig:
    """How camera frames become the policy's (4, size, size) uint8 observation."""

    mode: str = "rgbd"
    """Processor name, a key of ``stack.perception.observation.PROCESSORS``: ``rgbd`` (RGB plus scaled
    depth) or ``gray4`` (the last four grayscale frames, oldest first, the Atari convention)."""
    size: int = 84
    """Side of the square observation [px]; frames of another size are resized with ``INTER_AREA``."""
    depth_range: tuple[float, float] = (0.2, 2.0)
    """(near, far) [m] mapped linearly onto 0..255 in ``rgbd`` mode; nearer clips to 0, farther to 255."""
    missing_depth: int = 255
    """Value (0..255) written where the depth frame has no reading (0, negative, inf or NaN)."""
    color_order: ColorOrder = "rgb"
    """Channel order of the colour frames passed in."""
    crop_square: bool = False
    """Crop the centred square out of non-square frames before resizing (keeps the aspect ratio);
    when False the whole frame is squeezed to a square."""

    def __post_init__(self) -> None:
        if not isinstance(self.size, int) or self.size < 1:
            raise PerceptionError(f"size must be a positive int [px], got {self.size!r}")
        near, far = (float(v) for v in self.depth_range)
        if not (math.isfinite(near) and math.isfinite(far) and 0.0 <= near < far):
            raise PerceptionError(
                f"depth_range must be finite (near, far) [m] with 0 <= near < far, got {self.depth_range!r}"
            )
        if not 0 <= self.missing_depth <= 255:
            raise PerceptionError(f"missing_depth must lie in 0..255, got {self.missing_depth!r}")
        _check_color_order(self.color_order)


@dataclass(frozen=True)
class TargetConfig:
    """How the target object is segmented by colour and placed in 3-D.

    The default matches a saturated red cube (hue within 6 of 0, wrapping at 179) of 4 cm edge, and
    leaves out orange (hue 13 and up), grey and dark parts. ``TargetConfig.for_color`` builds the
    thresholds for another colour.
    """

    hue_ranges: tuple[tuple[int, int], ...] = ((0, 6), (173, HUE_MAX))
    """Inclusive OpenCV hue intervals (0..179, degrees / 2) that count as the target; a red target
    needs two, one on each side of 0."""
    saturation_min: int = 100
    """Least saturation (0..255) of a target pixel; leaves out grey surfaces and specular highlights."""
    value_min: int = 40
    """Least brightness (0..255) of a target pixel; leaves out faces in deep shadow."""
    object_size: float = 0.04
    """Edge of the cubic target [m]; the centre lies half of it below the top face."""
    min_area_px: int = 4
    """Fewest pixels of the largest target-coloured region for a detection."""
    min_top_face_px: int = 3
    """Fewest top-face pixels for the top-face estimate; below it the surface estimate is used."""
    top_face_tolerance: float = 0.001
    """Height band [m] below the highest target point that counts as the top face; raise it to the
    depth noise of a real sensor (a few mm at 1 m)."""
    color_order: ColorOrder = "rgb"
    """Channel order of the colour frames passed in."""

    def __post_init__(self) -> None:
        if not self.hue_ranges:
            raise PerceptionError("hue_ranges is empty; give at least one (low, high) interval in 0..179")
        for interval in self.hue_ranges:
            if len(interval) != 2 or not 0 <= interval[0] <= interval[1] <= HUE_MAX:
                raise PerceptionError(
                    f"hue interval {interval!r} must be (low, high) with 0 <= low <= high <= {HUE_MAX}; "
                    "split a range that wraps past 179 into two"
                )
        for name in ("saturation_min", "value_min"):
            if not 0 <= getattr(self, name) <= 255:
                raise PerceptionError(f"{name} must lie in 0..255, got {getattr(self, name)!r}")
        if not (math.isfinite(self.object_size) and self.object_size > 0.0):
            raise PerceptionError(f"object_size must be a positive edge length [m], got {self.object_size!r}")
        if not (math.isfinite(self.top_face_tolerance) and self.top_face_tolerance >= 0.0):
            raise PerceptionError(f"top_face_tolerance must be >= 0 [m], got {self.top_face_tolerance!r}")
        if self.min_area_px < 1 or self.min_top_face_px < 1:
            raise PerceptionError("min_area_px and min_top_face_px must be at least 1")
        _check_color_order(self.color_order)

    @classmethod
    def for_color(
        cls,
        rgb: tuple[int, int, int],
        hue_width: int = 6,
        object_size: float = 0.04,
        **overrides: object,
    ) -> TargetConfig:
        """Thresholds for a target of colour ``rgb`` (0..255 each): its hue +- ``hue_width``.

        The interval is split in two where it wraps past hue 0 / 179. ``overrides`` set any other field.
        """
        pixel = np.array([[rgb]], dtype=np.uint8)
        hue, saturation, _ = (int(c) for c in cv2.cvtColor(pixel, cv2.COLOR_RGB2HSV)[0, 0])
        if saturation < 60:
            raise PerceptionError(
                f"colour {rgb} is nearly grey (saturation {saturation}/255); colour segmentation needs a "
                "saturated target colour"
            )
        low, high = hue - hue_width, hue + hue_width
        period = HUE_MAX + 1
        if low < 0:
            ranges: tuple[tuple[int, int], ...] = ((0, high), (low + period, HUE_MAX))
        elif high > HUE_MAX:
            ranges = ((low, HUE_MAX), (0, high - period))
        else:
            ranges = ((low, high),)
        return cls(hue_ranges=ranges, object_size=object_size, **overrides)  # type: ignore[arg-type]
