"""The camera source: a video file written here plays back resized, in RGB, stamped and counted."""

import itertools
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from stack.bus.messages import IMAGE, CameraImage
from stack.bus.node import Node, Received
from stack.bus.session import BusConfig
from stack.drivers import DriverError
from stack.drivers.camera import CameraConfig, CameraError, VideoCaptureSource

FRAMES = 12
SIZE = (64, 48)  # width, height of the recorded video


def colour(i: int) -> tuple[int, int, int]:
    """RGB colour of frame ``i``: red fades into blue, green marks the index."""
    return (255 - 20 * i, 10 * i, 20 * i)


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("camera") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, SIZE)
    assert writer.isOpened()
    for i in range(FRAMES):
        frame = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
        frame[:] = colour(i)[::-1]  # OpenCV writes BGR
        frame[: SIZE[1] // 2, : SIZE[0] // 2] = 255  # a white top-left quadrant, to check the geometry
        writer.write(frame)
    writer.release()
    return path


def test_plays_a_file_resized_stamped_in_rgb(video: Path) -> None:
    clock = itertools.count(1000.0, 0.5)
    with VideoCaptureSource(
        CameraConfig(source=str(video), width=84, height=84), clock=lambda: next(clock)
    ) as cam:
        frames = list(cam.frames())
        assert cam.read() is None, "a stopped file stays ended"
    assert len(frames) == FRAMES
    for i, frame in enumerate(frames):
        assert frame.image.shape == (84, 84, 3) and frame.image.dtype == np.uint8
        assert frame.index == i and frame.stamp == 1000.0 + 0.5 * i
        assert frame.media_time == pytest.approx(i / 25.0, abs=1e-6)
        # JPEG is lossy: compare the bottom-right quadrant's mean colour loosely.
        np.testing.assert_allclose(frame.image[50:, 50:].reshape(-1, 3).mean(axis=0), colour(i), atol=6)
        assert frame.image[:35, :35].min() > 240, "the white quadrant should stay top-left after resizing"


def test_loops_a_file_when_asked(video: Path) -> None:
    with VideoCaptureSource(CameraConfig(source=str(video), width=32, height=24, at_end="loop")) as cam:
        frames = [cam.read() for _ in range(2 * FRAMES + 3)]
    assert all(f is not None for f in frames)
    assert [f.index for f in frames if f] == list(range(2 * FRAMES + 3))
    media = [f.media_time for f in frames if f]
    assert media[FRAMES] == 0.0 and media[2 * FRAMES + 2] == pytest.approx(2 / 25.0)
    first, again = frames[0], frames[FRAMES]
    assert first is not None and again is not None and first.image.shape == (24, 32, 3)
    np.testing.assert_array_equal(first.image, again.image)
    assert again.stamp >= first.stamp


@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("/no/such/clip.avi", "no video file at '/no/such/clip.avi'; check the path"),
        ("97", "check that /dev/video97 exists"),
        ("rtsp://127.0.0.1:9/none", "check the address and that the stream is up"),
    ],
)
def test_cannot_open_says_why(source: str, message: str) -> None:
    with pytest.raises(CameraError, match=message):
        VideoCaptureSource(CameraConfig(source=source, open_timeout=1.0)).open()


def test_a_file_that_is_not_a_video(tmp_path: Path) -> None:
    path = tmp_path / "notes.avi"
    path.write_text("not a video")
    with pytest.raises(CameraError, match="not a video OpenCV can decode"):
        VideoCaptureSource(CameraConfig(source=str(path))).open()


def test_read_before_open_and_bad_config(video: Path) -> None:
    with pytest.raises(CameraError, match="not open"):
        VideoCaptureSource(CameraConfig(source=str(video))).read()
    with pytest.raises(DriverError):
        CameraConfig(width=0)
    for timeout in (0.0, math.nan, math.inf):
        with pytest.raises(CameraError, match="open_timeout"):
            CameraConfig(open_timeout=timeout)
    assert CameraConfig(source="2").kind == "device" and CameraConfig(source="http://cam/x").kind == "url"


class FakeCapture:
    """A ``cv2.VideoCapture`` that delivers ``image`` again and again, as a camera does."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image

    def isOpened(self) -> bool:  # OpenCV's name
        return True

    def read(self) -> tuple[bool, np.ndarray]:
        return True, self.image.copy()

    def get(self, prop: int) -> float:
        return 0.0

    def release(self) -> None:
        pass


def test_refuses_frames_of_more_than_8_bits(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 16-bit Y16 frame (a depth or IR camera, CONVERT_RGB off) would wrap: 1000 would become 232."""
    y16 = np.full((480, 640), 1000, np.uint16)
    monkeypatch.setattr(cv2, "VideoCapture", lambda *args: FakeCapture(y16))
    with (
        VideoCaptureSource(CameraConfig(source="0")) as cam,
        pytest.raises(CameraError, match=r"delivers uint16 frames \(16 bits.*8-bit colour or gray"),
    ):
        cam.read()
    # An 8-bit gray frame, as V4L2 GREY delivers it with CONVERT_RGB off, is taken.
    grey = np.full((480, 640, 1), 200, np.uint8)
    monkeypatch.setattr(cv2, "VideoCapture", lambda *args: FakeCapture(grey))
    with VideoCaptureSource(CameraConfig(source="0")) as cam:
        frame = cam.read()
    assert frame is not None and frame.image.shape == (84, 84, 3)
    assert (frame.image == 200).all()


@pytest.mark.parametrize("size", [(640, 480), (480, 640)], ids=["landscape", "portrait"])
def test_crops_the_centre_to_the_output_aspect_ratio(tmp_path: Path, size: tuple[int, int]) -> None:
    """A centred square in a 640x480 frame stays square in the 84x84 image, as in the simulator's."""
    width, height = size
    path = tmp_path / "wide.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, size)
    assert writer.isOpened()
    frame = np.zeros((height, width, 3), np.uint8)
    side = 240  # half the short side: 42 px of the 84
    top, left = (height - side) // 2, (width - side) // 2
    frame[top : top + side, left : left + side] = 255
    writer.write(frame)
    writer.release()
    with VideoCaptureSource(CameraConfig(source=str(path), width=84, height=84)) as cam:
        delivered = cam.read()
    assert delivered is not None
    rows, cols = np.nonzero(delivered.image.mean(axis=2) > 128)
    marker_height, marker_width = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
    assert abs(int(marker_width) - int(marker_height)) <= 1, (marker_width, marker_height)
    assert marker_width == pytest.approx(42, abs=1) and marker_height == pytest.approx(42, abs=1)
    assert (rows.min() + rows.max()) / 2 == pytest.approx(41.5, abs=1)
    assert (cols.min() + cols.max()) / 2 == pytest.approx(41.5, abs=1)


def run_camera(*options: str) -> subprocess.CompletedProcess[str]:
    """``python -m stack.drivers.camera`` with ``options``, as a user runs it."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    args = [sys.executable, "-m", "stack.drivers.camera", *options]
    return subprocess.run(args, cwd=root, env=env, capture_output=True, text=True, timeout=30.0)


def test_cli_a_missing_device_is_one_line() -> None:
    result = run_camera("--source", "97", "--open-timeout", "1")
    assert result.returncode == 1, result.stderr
    assert result.stderr.splitlines() == [
        "error: cannot open camera source '97': check that /dev/video97 exists and no other program uses it"
    ], result.stderr


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (("--width", "0"), "image size 0x84 px must be positive"),
        (("--open-timeout", "0"), "open_timeout 0.0 s must be positive"),
    ],
)
def test_cli_a_bad_option_value_is_a_usage_error(option: tuple[str, str], message: str) -> None:
    result = run_camera(*option)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    last = result.stderr.splitlines()[-1]
    assert last.startswith("python -m stack.drivers.camera: error: ") and message in last, result.stderr


@pytest.mark.parametrize(
    ("stop_signal", "sigint_ignored"),
    [(signal.SIGINT, False), (signal.SIGINT, True), (signal.SIGTERM, False)],
    ids=["sigint", "sigint-started-ignored", "sigterm"],
)
def test_publishes_frames_on_the_image_key(video: Path, stop_signal: int, sigint_ignored: bool) -> None:
    """Both signals stop the node cleanly (exit 0), also where the shell started it with SIGINT ignored."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    root = Path(__file__).resolve().parents[1]
    args = [sys.executable, "-m", "stack.drivers.camera", "--source", str(video), "--at-end", "loop"]
    args += ["--rate", "50", "--listen", endpoint, "--duration", "30"]
    if sigint_ignored:  # as a shell starts a background job: the node must still stop on SIGINT
        args = ["bash", "-c", 'trap "" INT; exec "$@"', "bash", *args]
    env = {**os.environ, "PYTHONPATH": str(root)}
    publisher = subprocess.Popen(args, cwd=root, env=env, stderr=subprocess.PIPE, text=True)
    received: list[CameraImage] = []
    enough = threading.Event()

    def on_image(sample: Received[CameraImage]) -> None:
        received.append(sample.value)
        if len(received) >= 2 * FRAMES:
            enough.set()

    try:
        with Node("viewer", BusConfig(connect=(endpoint,))) as node:
            node.subscribe(node.keys.camera_image, IMAGE, on_image)
            assert enough.wait(timeout=20.0), "fewer frames than expected arrived"
            images = list(received[: 2 * FRAMES])
    finally:
        publisher.send_signal(stop_signal)
        _, log = publisher.communicate(timeout=10.0)
    assert publisher.returncode == 0, log
    assert all(image.data.shape == (84, 84, 3) and image.encoding == "rgb8" for image in images)
    assert all(image.frame_id == "camera" for image in images)
    stamps = [image.stamp for image in images]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert stamps[-1] == pytest.approx(time.time(), abs=20.0)
    # The video's colour sequence comes through in order, looping (a dropped image would skip one).
    indices = []
    for image in images:
        mean = image.data[50:, 50:].reshape(-1, 3).mean(axis=0)
        indices.append(int(np.argmin([np.abs(mean - colour(i)).sum() for i in range(FRAMES)])))
    steps = [(b - a) % FRAMES for a, b in itertools.pairwise(indices)]
    assert all(1 <= step <= 2 for step in steps) and steps.count(1) >= len(steps) - 2, indices
