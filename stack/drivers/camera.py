"""A real camera in place of the simulator's: OpenCV's ``VideoCapture``, resized and stamped.

``VideoCaptureSource`` reads a device (``"0"`` is ``/dev/video0``), a stream URL (``rtsp://…``,
``http://…``) or a video file, and returns RGB frames of the configured size stamped with the wall
clock at capture, the image the simulator publishes: each frame is centre-cropped to the output's
aspect ratio, then resized, so that a 640x480 camera gives the square view the policy was trained
on, not a squeezed one. Only 8-bit colour or gray sources are taken; a 16-bit one (a depth or IR
camera's Y16) is refused. ``python -m stack.drivers.camera --help`` publishes the frames on the bus
under the simulator's image key.

What it does not do, which a deployment must allow for:

- Colour only. A policy trained on ``rgbd`` observations (the shipped one is) also needs a depth
  frame of the same stamp on ``<namespace>/camera/depth``, which this driver does not publish: the
  policy node waits for it and sends no command. Serve a policy trained without depth (``gray4``)
  or add a depth source that publishes frames stamped as the colour ones.
- Wall-clock stamps. The frames are not stamped by the arm, so no joint state has their stamp:
  run the IK node with ``--latest-state`` (``python -m stack.bus.ik_node --latest-state``), or it
  finds no state to answer each command from.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.drivers.interface import DriverError


class CameraError(DriverError):
    """A camera source that cannot be opened or stops delivering; the message says how to fix it."""


@dataclass(frozen=True)
class CameraConfig:
    """Where the images come from and the size they are delivered at."""

    source: str = "0"
    """A device index (``0`` is ``/dev/video0``), a stream URL (``rtsp://``, ``http://``) or a video file."""
    width: int = 84
    """Width of the delivered images [px], as the simulator renders them."""
    height: int = 84
    """Height of the delivered images [px]."""
    at_end: Literal["loop", "stop"] = "stop"
    """At the end of a video file: start again (``loop``) or deliver no more frames (``stop``)."""
    open_timeout: float = 5.0
    """How long to wait for a stream to open and for each frame from it [s]."""

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise CameraError(
                f"image size {self.width}x{self.height} px must be positive; give a width and height of "
                "at least 1"
            )
        if self.at_end not in ("loop", "stop"):
            raise CameraError(f"at_end {self.at_end!r} must be 'loop' or 'stop'")
        if not 0 < self.open_timeout < math.inf:
            raise CameraError(f"open_timeout {self.open_timeout} s must be positive and finite")

    @property
    def kind(self) -> Literal["device", "url", "file"]:
        """What ``source`` names."""
        if self.source.isdigit():
            return "device"
        if "://" in self.source:
            return "url"
        return "file"


@dataclass(frozen=True)
class Frame:
    """One delivered image."""

    image: NDArray[np.uint8]
    """RGB pixels, shape (height, width, 3) uint8: the source's centre, cropped to this aspect ratio."""
    stamp: float
    """Wall-clock time of the capture [s]."""
    index: int
    """Frames delivered since the source opened, from 0 (it keeps counting when a file loops)."""
    media_time: float
    """Position of the frame in its stream [s]: from 0 at the start of a file; NaN when unknown."""


def _cv2() -> Any:
    import cv2

    return cv2


class VideoCaptureSource:
    """Frames from OpenCV's ``VideoCapture``; use as a context manager or call ``open``/``close``.

    Each frame is converted to RGB, centre-cropped to the aspect ratio of ``width`` x ``height``
    (the sides of a 640x480 frame go for a square output) and resized to that size [px], so that
    shapes keep their proportions. The source must deliver 8 bits per channel, colour or gray.

    ``clock`` gives the stamps (default ``time.time``), injectable so that tests can check them.
    """

    def __init__(self, config: CameraConfig, clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.clock = clock
        self._capture: Any = None
        self._index = 0
        self._ended = False

    def open(self) -> None:
        """Open the source.

        Raises:
            CameraError: naming the source and what to check.
        """
        if self._capture is not None:
            return
        cv2 = _cv2()
        config = self.config
        timeout_ms = int(config.open_timeout * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms]
        if config.kind == "file" and not Path(config.source).is_file():
            raise CameraError(f"no video file at {config.source!r}; check the path")
        if config.kind == "device":
            capture = cv2.VideoCapture(int(config.source), cv2.CAP_ANY, params)
        else:
            capture = cv2.VideoCapture(config.source, cv2.CAP_ANY, params)
        if not capture.isOpened():
            capture.release()
            hint = {
                "device": f"check that /dev/video{config.source} exists and no other program uses it",
                "url": "check the address and that the stream is up",
                "file": "the file is not a video OpenCV can decode; re-encode it (for example as MJPG .avi)",
            }[config.kind]
            raise CameraError(f"cannot open camera source {config.source!r}: {hint}")
        self._capture = capture
        self._index = 0
        self._ended = False

    def close(self) -> None:
        """Release the source."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __enter__(self) -> VideoCaptureSource:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _grab(self) -> tuple[NDArray[np.uint8] | None, float]:
        capture = self._capture
        ok, image = capture.read()
        stamp = self.clock()
        if ok or self.config.kind != "file" or self.config.at_end == "stop":
            return (image if ok else None), stamp
        capture.set(_cv2().CAP_PROP_POS_FRAMES, 0)
        ok, image = capture.read()
        return (image if ok else None), self.clock()

    def read(self) -> Frame | None:
        """The next frame, or None once a file has ended with ``at_end="stop"``.

        Raises:
            CameraError: when the source is not open, a device or stream stops delivering, or it
                delivers frames that are not 8-bit colour or gray (a 16-bit depth or IR frame).
        """
        if self._capture is None:
            raise CameraError("the camera source is not open; call open() or use it in a with block")
        if self._ended:
            return None
        image, stamp = self._grab()
        if image is None:
            if self.config.kind != "file":
                raise CameraError(
                    f"camera source {self.config.source!r} stopped delivering frames; check its "
                    "connection, then open it again"
                )
            if self._index == 0 or self.config.at_end == "loop":
                raise CameraError(f"video file {self.config.source!r} holds no frame OpenCV can decode")
            self._ended = True
            return None
        milliseconds = float(self._capture.get(_cv2().CAP_PROP_POS_MSEC))
        media_time = milliseconds / 1000.0 if self.config.kind == "file" else float("nan")
        frame = Frame(self._convert(image), stamp, self._index, media_time)
        self._index += 1
        return frame

    def frames(self) -> Iterator[Frame]:
        """Frames until the source ends (a file with ``at_end="stop"``); a live source never does."""
        while (frame := self.read()) is not None:
            yield frame

    def _convert(self, image: NDArray[Any]) -> NDArray[np.uint8]:
        cv2 = _cv2()
        source = self.config.source
        # A wider type would be wrapped modulo 256 on the way to uint8 (1000 becomes 232).
        if image.dtype != np.uint8:
            raise CameraError(
                f"camera source {source!r} delivers {image.dtype} frames "
                f"({image.dtype.itemsize * 8} bits per channel, as a depth or IR camera's Y16); the "
                "driver takes 8-bit colour or gray only: use the camera's colour stream or an 8-bit "
                "pixel format (MJPG, YUYV, GREY), with OpenCV's CONVERT_RGB on"
            )
        channels = 1 if image.ndim == 2 else image.shape[2] if image.ndim == 3 else 0
        if channels not in (1, 3, 4):
            raise CameraError(
                f"camera source {source!r} delivers frames of shape {image.shape}, not gray, BGR or "
                "BGRA; leave OpenCV's CONVERT_RGB on so that it decodes the camera's pixel format"
            )
        if channels == 1:
            image = cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2RGB)
        elif channels == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        else:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        size = (self.config.width, self.config.height)
        # Crop the centre to the output's aspect ratio: a stretched frame would not look like the
        # simulator's images the policy was trained on.
        height, width = image.shape[:2]
        if width * size[1] > height * size[0]:
            keep = max(1, round(height * size[0] / size[1]))
            left = (width - keep) // 2
            image = image[:, left : left + keep]
        elif width * size[1] < height * size[0]:
            keep = max(1, round(width * size[1] / size[0]))
            top = (height - keep) // 2
            image = image[top : top + keep]
        if image.shape[1::-1] != size:
            shrinking = image.shape[1] > size[0] or image.shape[0] > size[1]
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
        return np.ascontiguousarray(image, dtype=np.uint8)


def add_camera_arguments(parser: argparse.ArgumentParser) -> None:
    """The source options of :class:`CameraConfig` on ``parser``."""
    defaults = CameraConfig()
    group = parser.add_argument_group("camera")
    group.add_argument(
        "--source",
        default=defaults.source,
        help="device index (0 is /dev/video0), stream URL (rtsp://, http://) or video file",
    )
    group.add_argument("--width", type=int, default=defaults.width, help="image width [px]")
    group.add_argument("--height", type=int, default=defaults.height, help="image height [px]")
    group.add_argument(
        "--at-end",
        choices=("loop", "stop"),
        default=defaults.at_end,
        help="what a video file does at its end",
    )
    group.add_argument(
        "--open-timeout", type=float, default=defaults.open_timeout, help="wait for a stream to open [s]"
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m stack.drivers.camera``: publish a camera's frames on the simulator's image key."""
    # The bus is imported here: the capture source itself works without it.
    from stack.bus.node import add_run_arguments, configure_logging, stop_on_interrupt
    from stack.bus.session import add_bus_arguments

    parser = argparse.ArgumentParser(
        prog="python -m stack.drivers.camera",
        description="Publish a real camera's frames (OpenCV VideoCapture: a device, a stream or a video "
        "file; 8-bit colour or gray), centre-cropped to the output's aspect ratio, resized and stamped "
        "with the wall-clock capture time, on the key the simulator's images use "
        "(<namespace>/camera/image, sensor_msgs/msg/Image rgb8). Colour only: a policy trained on rgbd "
        "observations (the shipped one) also needs depth frames of the same stamp, which this driver "
        "does not publish. The stamps are not the arm's: run the IK node with --latest-state.",
    )
    add_camera_arguments(parser)
    parser.add_argument("--rate", type=float, default=20.0, help="frames per second to publish at most [Hz]")
    parser.add_argument("--frame-id", default="camera", help="frame_id of each image")
    parser.add_argument("--name", default="camera", help="node name seen by the tools")
    add_run_arguments(parser)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error("--rate must be positive")
    try:
        config = CameraConfig(
            source=args.source,
            width=args.width,
            height=args.height,
            at_end=args.at_end,
            open_timeout=args.open_timeout,
        )
    except CameraError as error:  # a bad option value, as argparse's own
        parser.error(str(error))
    configure_logging(args.log_level)
    if args.log_level.upper() != "DEBUG":
        # OpenCV's own warnings on a failed open repeat, less clearly, what the CameraError says.
        import cv2.utils.logging

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    stop_on_interrupt()
    try:
        _publish(config, args)
    except CameraError as error:  # no such device, or it failed; the message says what to do
        print(f"error: {error}", file=sys.stderr)
        return 1
    return 0


def _publish(config: CameraConfig, args: argparse.Namespace) -> None:
    """Publish ``config``'s frames with ``main``'s options ``args`` until the source or duration ends.

    Raises:
        CameraError: when the source cannot be opened or fails.
    """
    from stack.bus.messages import IMAGE, CameraImage
    from stack.bus.node import Node
    from stack.bus.session import bus_config_from_args

    deadline = time.monotonic() + args.duration if args.duration is not None else float("inf")
    with VideoCaptureSource(config) as source, Node(args.name, bus_config_from_args(args)) as node:
        images = node.publisher(node.keys.camera_image, IMAGE)
        node.event("camera_started", source=config.source, width=config.width, height=config.height)
        next_frame = time.monotonic()
        try:
            for frame in source.frames():
                images.put(CameraImage(frame.image, frame.stamp, args.frame_id))
                # Paced to the rate; a source slower than the rate is not caught up in a burst.
                next_frame = max(next_frame + 1.0 / args.rate, time.monotonic())
                if next_frame >= deadline:
                    break
                time.sleep(max(0.0, next_frame - time.monotonic()))
        except KeyboardInterrupt:
            node.log.info("interrupted; leaving the bus")
        node.event("camera_stopped", frames=images.seq)


if __name__ == "__main__":
    cli.run(main)
