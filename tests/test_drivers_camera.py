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
