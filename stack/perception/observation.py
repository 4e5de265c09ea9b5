"""Camera frames to the policy's observation: (4, size, size) uint8, channels first.

Two processors, chosen by name through ``PROCESSORS``:

- ``rgbd``: channels R, G, B and depth, the depth mapped linearly from ``depth_range`` (near, far) [m]
  onto 0..255 (clipped; pixels without a reading get ``missing_depth``).
- ``gray4``: the grayscale of the last four frames, oldest first, newest last (the Atari convention);
  ``reset`` fills all four with the episode's first frame.

Frames in: colour (H, W, 3) uint8 and depth (H, W) float [m] (z-depth; 0, inf or NaN mean no reading),
from any source. Frames already at the observation size are not resized; others are resized with
``cv2.INTER_AREA`` (depth over its valid readings only, see ``depth_to_uint8``).
"""

from __future__ import annotations

import abc
from typing import ClassVar, TypeVar, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from stack.perception.config import PerceptionConfig
from stack.perception.exceptions import PerceptionError

Frame = NDArray[np.uint8]
ImageT = TypeVar("ImageT", NDArray[np.uint8], NDArray[np.floating], NDArray[np.float32])

_GRAY_CODES = {"rgb": cv2.COLOR_RGB2GRAY, "bgr": cv2.COLOR_BGR2GRAY}


def check_color(rgb: object, name: str = "rgb") -> NDArray[np.uint8]:
    """``rgb`` as an (H, W, 3) uint8 array, or a PerceptionError saying what is wrong with it."""
    if not isinstance(rgb, np.ndarray):
        raise PerceptionError(f"{name} must be a numpy array (H, W, 3) uint8, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PerceptionError(
            f"{name} must have shape (H, W, 3), got {rgb.shape}; drop an alpha channel with {name}[..., :3]"
        )
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise PerceptionError(
            f"{name} is empty, shape {rgb.shape}; pass a frame with at least one row and one column"
        )
    if rgb.dtype != np.uint8:
        raise PerceptionError(
            f"{name} must be uint8 (0..255), got {rgb.dtype}; convert float images in [0, 1] with "
            f"(np.clip({name}, 0, 1) * 255).astype(np.uint8)"
        )
    if rgb.strides[2] != 1 or rgb.strides[1] != 3:
        # OpenCV needs packed pixels; a reversed or strided channel view is copied once.
        rgb = np.ascontiguousarray(rgb)
    return rgb


def check_depth(depth: object, shape: tuple[int, int], name: str = "depth") -> NDArray[np.floating]:
    """``depth`` as an (H, W) float array matching ``shape``, or a PerceptionError saying what is wrong."""
    if not isinstance(depth, np.ndarray):
        raise PerceptionError(f"{name} must be a numpy array (H, W) float32 [m], got {type(depth).__name__}")
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    if depth.shape != shape:
        raise PerceptionError(
            f"{name} has shape {depth.shape} but the colour frame is {shape}; pass matching frames"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise PerceptionError(
            f"{name} must be float metres, got {depth.dtype}; convert a 16-bit millimetre image with "
            f"{name}.astype(np.float32) / 1000"
        )
    if depth.strides[1] != depth.itemsize:
        depth = np.ascontiguousarray(depth)
    return depth


def crop_center_square(image: ImageT) -> ImageT:
    """The centred square of ``image`` (H, W, ...), a view."""
    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    return image[top : top + side, left : left + side]


def resize(image: ImageT, size: int) -> ImageT:
    """``image`` at ``size`` x ``size`` with ``INTER_AREA``; the input itself when already that size."""
    if image.shape[0] == size and image.shape[1] == size:
        return image
    return cast(ImageT, cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA))


def depth_to_uint8(
    depth: NDArray[np.floating], depth_range: tuple[float, float], size: int, missing: int = 255
) -> NDArray[np.uint8]:
    """Depth (H, W) [m] mapped linearly from ``depth_range`` (near, far) onto 0..255, shape (size, size).

    Values beyond the range clip to 0 or 255; pixels without a reading (0, negative, inf, NaN) get
    ``missing``. A frame of another size is resized with ``INTER_AREA`` over the readings only: each
    output pixel is the mean of the valid readings it covers, or ``missing`` where fewer than half
    of what it covers has a reading, so a missing reading is never averaged into a made-up depth.
    (A frame with every reading, the simulator's, resizes exactly as a plain ``INTER_AREA`` does.)
    """
    near, far = depth_range
    scale = 255.0 / (far - near)
    scaled = np.subtract(depth, near, dtype=np.float32)
    scaled *= scale
    np.clip(scaled, 0.0, 255.0, out=scaled)
    # NaN compares false, so this one test catches NaN, inf, 0 and negative readings.
    with np.errstate(invalid="ignore"):
        invalid = ~((depth > 0.0) & (depth < np.inf))
    if (scaled.shape[0] == size and scaled.shape[1] == size) or not invalid.any():
        scaled[invalid] = missing
        scaled = resize(scaled, size)
    else:
        scaled = _resize_valid(scaled, invalid, size, missing)
    scaled += 0.5
    return scaled.astype(np.uint8)


def _resize_valid(
    scaled: NDArray[np.float32], invalid: NDArray[np.bool_], size: int, missing: int
) -> NDArray[np.float32]:
    """``scaled`` resized by the area mean of its valid pixels; ``missing`` where under half are valid."""
    scaled[invalid] = 0.0  # NaN times a zero weight would stay NaN
    fraction = resize((~invalid).astype(np.float32), size)
    total = resize(scaled, size)
    mean = np.full_like(total, float(missing))
    enough = fraction >= 0.5
    np.divide(total, fraction, out=mean, where=enough)
    return np.minimum(mean, 255.0, out=mean)


class FrameStack:
    """The last ``n_frames`` uint8 frames (H, W), oldest first; ``reset`` fills every slot with the first."""

    def __init__(self, n_frames: int, frame_shape: tuple[int, int]) -> None:
        if n_frames < 1:
            raise PerceptionError(f"n_frames must be at least 1, got {n_frames}")
        self._frames = np.zeros((n_frames, *frame_shape), dtype=np.uint8)
        self._started = False

    @property
    def started(self) -> bool:
        """Whether ``reset`` has been called since construction."""
        return self._started

    def _check(self, frame: Frame) -> None:
        if frame.shape != self._frames.shape[1:]:
            raise PerceptionError(f"frame has shape {frame.shape}, the stack holds {self._frames.shape[1:]}")

    def reset(self, first_frame: Frame) -> Frame:
        """Start an episode: every slot holds ``first_frame``; returns the stack (n, H, W), a copy."""
        self._check(first_frame)
        self._frames[:] = first_frame
        self._started = True
        return self._frames.copy()

    def push(self, frame: Frame) -> Frame:
        """Drop the oldest frame and append ``frame``; returns the stack (n, H, W), a copy."""
        if not self._started:
            raise PerceptionError(
                "FrameStack.push before reset; call reset(first_frame) at the episode start"
            )
        self._check(frame)
        self._frames[:-1] = self._frames[1:]
        self._frames[-1] = frame
        return self._frames.copy()


class ObservationProcessor(abc.ABC):
    """Turns camera frames into observations (4, size, size) uint8.

    ``reset`` at the start of an episode and ``step`` after each later frame; both check the frames,
    crop them when configured, and hand them to ``_observe``.
    """

    channels: ClassVar[int] = 4
    """Observation channels."""
    needs_depth: ClassVar[bool]
    """Whether the processor reads the depth frame."""

    def __init__(self, config: PerceptionConfig | None = None) -> None:
        self.config = config if config is not None else PerceptionConfig()

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """(channels, size, size) of every observation."""
        return (self.channels, self.config.size, self.config.size)

    def reset(self, rgb: Frame, depth: NDArray[np.floating] | None = None) -> Frame:
        """Observation (4, size, size) uint8 of the episode's first frame; clears any history."""
        return self._observe(*self._prepare(rgb, depth), first=True)

    def step(self, rgb: Frame, depth: NDArray[np.floating] | None = None) -> Frame:
        """Observation (4, size, size) uint8 after a new frame."""
        return self._observe(*self._prepare(rgb, depth), first=False)

    def _prepare(
        self, rgb: Frame, depth: NDArray[np.floating] | None
    ) -> tuple[Frame, NDArray[np.floating] | None]:
        rgb = check_color(rgb)
        if self.needs_depth:
            if depth is None:
                raise PerceptionError(
                    f"mode {self.config.mode!r} needs a depth frame; "
                    "pass depth (H, W) [m] or use mode 'gray4'"
                )
            depth = check_depth(depth, rgb.shape[:2])
        else:
            depth = None
        if self.config.crop_square:
            rgb = crop_center_square(rgb)
            depth = None if depth is None else crop_center_square(depth)
        return rgb, depth

    @abc.abstractmethod
    def _observe(self, rgb: Frame, depth: NDArray[np.floating] | None, *, first: bool) -> Frame:
        """Observation from checked frames; ``first`` marks the episode start."""


class RgbdProcessor(ObservationProcessor):
    """Channels R, G, B and scaled depth of the current frame."""

    needs_depth = True

    def _observe(self, rgb: Frame, depth: NDArray[np.floating] | None, *, first: bool) -> Frame:
        assert depth is not None  # _prepare guarantees it for needs_depth
        size = self.config.size
        out = np.empty((4, size, size), dtype=np.uint8)
        small = resize(rgb, size)
        out[:3] = (small if self.config.color_order == "rgb" else small[..., ::-1]).transpose(2, 0, 1)
        out[3] = depth_to_uint8(depth, self.config.depth_range, size, self.config.missing_depth)
        return out


class Gray4Processor(ObservationProcessor):
    """Grayscale of the last four frames, oldest first; the depth frame is ignored."""

    needs_depth = False

    def __init__(self, config: PerceptionConfig | None = None) -> None:
        super().__init__(config)
        self.frames = FrameStack(self.channels, (self.config.size, self.config.size))

    def _observe(self, rgb: Frame, depth: NDArray[np.floating] | None, *, first: bool) -> Frame:
        gray = cast(Frame, cv2.cvtColor(rgb, _GRAY_CODES[self.config.color_order]))
        gray = resize(gray, self.config.size)
        if first:
            return self.frames.reset(gray)
        if not self.frames.started:
            raise PerceptionError(
                "gray4: step() before reset(); call reset(rgb) with the episode's first frame"
            )
        return self.frames.push(gray)


PROCESSORS: dict[str, type[ObservationProcessor]] = {"rgbd": RgbdProcessor, "gray4": Gray4Processor}
"""Observation mode name -> processor class."""


def make_processor(config: PerceptionConfig | None = None) -> ObservationProcessor:
    """The processor ``config.mode`` names.

    Raises:
        PerceptionError: for an unknown mode, listing the known ones.

    """
    config = config if config is not None else PerceptionConfig()
    if config.mode not in PROCESSORS:
        raise PerceptionError(f"unknown observation mode {config.mode!r}; choose one of {sorted(PROCESSORS)}")
    return PROCESSORS[config.mode](config)
