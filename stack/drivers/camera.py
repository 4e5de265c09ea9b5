"""A real camera in place of the simulator's: OpenCV's ``VideoCapture``, resized and stamped.

``VideoCaptureSource`` reads a device (``"0"`` is ``/dev/video0``), a stream URL (``rtsp://…``,
``http://…``) or a video file, and returns RGB frames of the configured size stamped with the wall
clock at capture, the image the simulator publishes. ``python -m stack.drivers.camera --help``
publishes them on the bus under the simulator's image key.
"""

from __future__ import annotations

import argparse
import math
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
            raise CameraError(f"image size {self.width}x{self.height} must be positive")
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
    """RGB pixels, shape (height, width, 3) uint8."""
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
            CameraError: when the source is not open, or a device or stream stops delivering.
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

    def _convert(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        cv2 = _cv2()
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
        else:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        size = (self.config.width, self.config.height)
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
    from stack.bus.messages import IMAGE, CameraImage
    from stack.bus.node import Node, add_run_arguments, configure_logging, stop_on_interrupt
    from stack.bus.session import add_bus_arguments, bus_config_from_args

    parser = argparse.ArgumentParser(
        prog="python -m stack.drivers.camera",
        description="Publish a real camera's frames (OpenCV VideoCapture: a device, a stream or a video "
        "file), resized and stamped with the capture time, on the key the simulator's images use "
        "(<namespace>/camera/image, sensor_msgs/msg/Image rgb8).",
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
    config = CameraConfig(
        source=args.source,
        width=args.width,
        height=args.height,
        at_end=args.at_end,
        open_timeout=args.open_timeout,
    )
    configure_logging(args.log_level)
    stop_on_interrupt()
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
    return 0


if __name__ == "__main__":
    cli.run(main)
