"""Camera frames to observations and target positions: numpy and OpenCV only, for frames from any source.

- ``make_processor(PerceptionConfig(mode="rgbd" | "gray4"))``: (4, 84, 84) uint8 observations.
- ``TargetLocalizer().locate(rgb, depth, camera)``: the target cube's centre in the world.
- ``CameraModel``: the pinhole camera (OpenCV convention) both of them rely on.
"""

from stack.perception.camera_model import OPENCV_FROM_OPENGL, CameraModel
from stack.perception.config import PerceptionConfig, TargetConfig
from stack.perception.exceptions import PerceptionError
from stack.perception.localize import Detection, TargetEstimate, TargetLocalizer, world_from_base
from stack.perception.observation import (
    PROCESSORS,
    FrameStack,
    Gray4Processor,
    ObservationProcessor,
    RgbdProcessor,
    depth_to_uint8,
    make_processor,
)

__all__ = [
    "OPENCV_FROM_OPENGL",
    "PROCESSORS",
    "CameraModel",
    "Detection",
    "FrameStack",
    "Gray4Processor",
    "ObservationProcessor",
    "PerceptionConfig",
    "PerceptionError",
    "RgbdProcessor",
    "TargetConfig",
    "TargetEstimate",
    "TargetLocalizer",
    "depth_to_uint8",
    "make_processor",
    "world_from_base",
]
