"""The monitoring tools, run as processes against a live loop: monitor, echo, record, replay, video."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bus_fakes import FakeCameraArm, FakeTask, controller, policy
from bus_helpers import hub_and_peer
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from stack.bus.arm_node import ArmNode, ArmNodeConfig, ClockMode
from stack.bus.ik_node import IkNode
from stack.bus.keys import Keys
from stack.bus.messages import GRIPPER, JOINT_STATE, WIRE_JOINT_NAMES, CdrWriter
from stack.bus.node import Node
from stack.bus.policy_node import PolicyNode
from stack.bus.session import BusConfig
from stack.bus.tools.echo import describe, json_line
from stack.bus.tools.monitor import Monitor
from stack.bus.tools.record import Recorder
from stack.bus.tools.replay import replay

PERIOD = 0.02


@contextmanager
def loop(config: ArmNodeConfig, task: bool = False) -> Iterator[str]:
    """The arm (a fake with a camera, and a task if asked), IK and policy nodes running; their endpoint."""
    hub, peer = hub_and_peer()
    driver = FakeCameraArm()
    arm = ArmNode(driver, config, hub, task=FakeTask(driver) if task else None)
    nodes = (arm, IkNode(controller, bus=peer), PolicyNode(policy, bus=peer))
    threads = [threading.Thread(target=n.run, kwargs={"duration": 300.0}) for n in nodes]
    for thread in threads:
        thread.start()
    try:
        assert hub.listen is not None
        yield hub.listen[0]
    finally:
        for node in nodes:
            node.stop()
        for thread in threads:
            thread.join(10)
        for node in nodes:
            node.close()


@pytest.fixture(scope="module")
def live() -> Iterator[str]:
    """A running realtime loop (arm with camera, IK, policy) at 50 Hz; yields its endpoint."""
    with loop(ArmNodeConfig(period=PERIOD, watchdog=0.5)) as endpoint:
        yield endpoint


def tool(name: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", f"stack.bus.tools.{name}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_monitor_shows_rates_nodes_status_and_invalid_samples(live: str) -> None:
    sender = Node("prankster", BusConfig(connect=(live,)))
    stop = threading.Event()

    def send_garbage() -> None:
        while not stop.is_set():
            sender.session.put(sender.keys.cmd_gripper, GRIPPER.encode(7.0))
            time.sleep(0.05)

    thread = threading.Thread(target=send_garbage)
    thread.start()
    try:
        out = tool("monitor", "--connect", live, "--duration", "3", "--interval", "1", "--json")
    finally:
        stop.set()
        thread.join()
        sender.close()
    assert out.returncode == 0, out.stderr
    snapshot = json.loads(out.stdout.strip().splitlines()[-1])
    keys = snapshot["keys"]
    for key in (
        "stack/arm0/joint_states",
        "stack/arm0/camera/image",
        "stack/arm0/cmd/joint",
        "stack/arm0/cmd/cartesian",
    ):
        assert keys[key]["count"] > 20, key
        assert 15 < keys[key]["rate_hz"] < 75, (key, keys[key]["rate_hz"])
        assert keys[key]["invalid"] == 0 and keys[key]["age_s"] < 1.0
    assert keys["stack/arm0/cmd/gripper"]["invalid"] > 5
    assert "range" in keys["stack/arm0/cmd/gripper"]["last_error"]
    assert {"arm", "ik", "policy"} <= set(snapshot["nodes"])
    assert snapshot["status"]["clock"] == "realtime" and snapshot["status"]["holding"] is False


def test_monitor_table_is_readable(live: str) -> None:
    out = tool("monitor", "--connect", live, "--duration", "1.5", "--interval", "0.5")
    assert out.returncode == 0, out.stderr
    assert "joint_states" in out.stdout and "nodes alive:" in out.stdout and "arm: moving" in out.stdout


def test_echo_prints_decoded_samples(live: str) -> None:
    out = tool("echo", "joint_states", "--connect", live, "--count", "5", "--json", "--duration", "20")
    assert out.returncode == 0, out.stderr
    records = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(records) == 5
    assert all(r["type"] == "sensor_msgs/msg/JointState" and r["valid"] for r in records)
    assert records[0]["message"]["name"] == list(WIRE_JOINT_NAMES)
    seqs = [r["seq"] for r in records]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    out = tool("echo", "camera/image", "--connect", live, "--count", "1", "--duration", "20")
    assert "stack/arm0/camera/image #" in out.stdout
    assert '"encoding": "rgb8"' in out.stdout and '"shape": [768]' in out.stdout


def test_echo_json_of_a_nan_sample_is_strict_json() -> None:
    writer = CdrWriter()
    writer.f64(float("nan"))
    record = describe(Keys(), "stack/arm0/cmd/gripper", writer.payload(), None, False)
    assert record["valid"] is False and "nan" in record["error"]

    def refuse(token: str) -> None:
        raise ValueError(f"not strict JSON: {token}")

    parsed = json.loads(json_line(record), parse_constant=refuse)
    assert parsed["message"] == {"data": "nan"}


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    """What Monitor.on_sample reads of a zenoh.Sample."""

    key_expr: str
    payload: _Payload
    attachment: None = None


@pytest.mark.parametrize("validate", [True, False])
def test_monitor_counts_a_malformed_event_whether_or_not_it_validates(validate: bool) -> None:
    monitor = Monitor(Keys(), validate=validate)
    good = CdrWriter()
    good.string('{"event": "hold", "reason": "test"}')
    for payload in (b"\x00\x01\x00\x00garbage", good.payload()):
        monitor.on_sample(_Sample("stack/arm0/events", _Payload(payload)))  # type: ignore[arg-type]
    assert monitor.stats["stack/arm0/events"].invalid == 1
    assert list(monitor.events) == [{"event": "hold", "reason": "test"}]


@pytest.mark.parametrize(
    "args",
    [("echo", "joint_states", "--count", "100000"), ("monitor", "--interval", "0.2", "--no-status")],
    ids=["echo", "monitor"],
)
def test_a_tool_whose_reader_leaves_stops_quietly(live: str, args: tuple[str, ...]) -> None:
    """``echo ... | head -1``: the tool ends at its next line, exit 0, no traceback."""
    name, *rest = args
    proc = subprocess.Popen(
        [sys.executable, "-m", f"stack.bus.tools.{name}", *rest, "--connect", live, "--duration", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    try:
        assert proc.stdout.readline()
        proc.stdout.close()
        returncode = proc.wait(timeout=30)
    finally:
        proc.kill()
    stderr = proc.stderr.read()
    proc.stderr.close()
    assert returncode == 0, stderr
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr, stderr


def test_record_writes_mcap_that_independent_readers_read(live: str, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    out = tool("record", str(path), "--connect", live, "--duration", "2.5")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    written = summary["written"]
    assert written["stack/arm0/joint_states"] > 30 and written["stack/arm0/camera/image"] > 30
    assert summary["invalid"] == {}
    # mcap + mcap_ros2: types from the embedded schemas, every message decodes.
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    with path.open("rb") as stream:
        for schema, channel, _message, ros_msg in make_reader(
            stream, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            types[channel.topic] = schema.name if schema else ""
            if channel.topic.endswith("camera/image"):
                assert (ros_msg.height, ros_msg.width, ros_msg.encoding) == (16, 16, "rgb8")
    assert counts == {f"/{key}": n for key, n in written.items()}
    assert types["/stack/arm0/joint_states"] == "sensor_msgs/msg/JointState"
    assert types["/stack/arm0/camera/image"] == "sensor_msgs/msg/Image"
    assert types["/stack/arm0/cmd/cartesian"] == "geometry_msgs/msg/Vector3Stamped"
    with path.open("rb") as stream:
        reader = make_reader(stream)
        header_profile = reader.get_header().profile
        summary_record = reader.get_summary()
    assert summary_record is not None and summary_record.statistics is not None
    assert header_profile == "ros2" and summary_record.statistics.message_count == sum(written.values())
    # rosbags reads the bare MCAP file with its own CDR decoder.
    with AnyReader([path]) as bag:
        by_topic = {c.topic: c for c in bag.connections}
        assert by_topic["/stack/arm0/joint_states"].msgtype == "sensor_msgs/msg/JointState"
        seen = 0
        for connection, _time, raw in bag.messages(connections=[by_topic["/stack/arm0/joint_states"]]):
            msg: Any = bag.deserialize(raw, connection.msgtype)
            assert list(msg.name) == list(WIRE_JOINT_NAMES) and np.all(np.isfinite(msg.position))
            seen += 1
        assert seen == written["stack/arm0/joint_states"]


def test_record_keys_before_the_file(live: str, tmp_path: Path) -> None:
    """``--keys`` takes one value (comma-separated) per option, so OUT may follow it."""
    path = tmp_path / "two.mcap"
    args = ("--connect", live, "--duration", "1.5", "--keys", "joint_states", "--keys", "camera/image,")
    out = tool("record", *args, str(path))
    assert out.returncode == 0, out.stderr
    written = json.loads(out.stdout.strip().splitlines()[-1])["written"]
    assert set(written) == {"stack/arm0/joint_states", "stack/arm0/camera/image"}


def test_replay_republishes_with_the_original_timing(live: str, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    assert tool("record", str(path), "--connect", live, "--duration", "2").returncode == 0
    with path.open("rb") as stream:
        times = [
            m.log_time
            for _, c, m in make_reader(stream).iter_messages()
            if c.topic == "/stack/arm0/joint_states"
        ]
    span = (max(times) - min(times)) / 1e9
    # Replay into another namespace, so the live loop does not hear it.
    hub, _ = hub_and_peer(namespace="replayed/arm0")
    listener = Node("listener", hub)
    arrivals: list[float] = []
    listener.subscribe(listener.keys.joint_states, JOINT_STATE, lambda s: arrivals.append(time.monotonic()))
    assert hub.listen is not None
    out = tool(
        "replay", str(path), "--connect", hub.listen[0], "--namespace", "replayed/arm0", "--wait", "1.0"
    )
    listener.close()
    assert out.returncode == 0, out.stderr
    published = json.loads(out.stdout.strip().splitlines()[-1])["published"]
    assert published["replayed/arm0/joint_states"] == len(times)
    assert not any("cmd/" in key for key in published)  # commands stay out unless asked for
    assert len(arrivals) == len(times)
    assert abs((arrivals[-1] - arrivals[0]) - span) < 0.25 + 0.1 * span


@pytest.mark.parametrize("end", ["duration", "stop"])
def test_replay_ends_in_the_middle_of_a_gap(tmp_path: Path, end: str) -> None:
    """A recording with a minute between two messages: --duration and Ctrl-C end the wait."""
    path = tmp_path / "gap.mcap"
    recorder = Recorder(path, Keys())
    payload = GRIPPER.encode(1.0)
    for log_time in (1_000_000_000, 61_000_000_000):
        recorder.write("stack/arm0/cmd/gripper", payload, None, log_time)
    recorder.close()
    stop = threading.Event()
    hub, _ = hub_and_peer()
    with Node("replayer", hub) as node:
        started = time.monotonic()
        if end == "duration":
            published = replay(node, path, with_commands=True, stop=stop, duration=0.5)
        else:
            threading.Timer(0.5, stop.set).start()
            published = replay(node, path, with_commands=True, stop=stop)
        elapsed = time.monotonic() - started
    assert published == {"stack/arm0/cmd/gripper": 1}
    assert elapsed < 30.0  # not the minute to the second message


def test_video_saves_gif_png_and_mp4(live: str, tmp_path: Path) -> None:
    import cv2
    from PIL import Image

    path = tmp_path / "run.mcap"
    assert tool("record", str(path), "--connect", live, "--duration", "1.5").returncode == 0
    gif = tmp_path / "run.gif"
    out = tool("video", str(gif), "--mcap", str(path), "--overlay", "--scale", "4", "--count", "12")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["frames"] == 12
    with Image.open(gif) as image:
        assert image.size == (64, 64)
        durations = []
        for index in range(
            getattr(image, "n_frames", 1)
        ):  # Pillow merges identical neighbours, adding their durations
            image.seek(index)
            durations.append(image.info["duration"])
    assert sum(durations) == 12 * 50
    frames = tmp_path / "frames"
    assert tool("video", str(frames), "--mcap", str(path), "--count", "5").returncode == 0
    assert len(sorted(frames.glob("frame_*.png"))) == 5
    mp4 = tmp_path / "live.mp4"
    out = tool("video", str(mp4), "--connect", live, "--count", "10", "--duration", "30")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["frames"] == 10
    assert cv2.VideoCapture(str(mp4)).get(cv2.CAP_PROP_FRAME_COUNT) == 10


@pytest.mark.parametrize("name", ["monitor", "echo", "record", "replay", "video", "reset"])
def test_tools_have_help(name: str) -> None:
    out = tool(name, "--help")
    assert out.returncode == 0 and "--connect" in out.stdout and "--listen" in out.stdout


def test_tools_import_neither_torch_nor_dartpy() -> None:
    code = (
        "import sys, stack.bus.tools.monitor, stack.bus.tools.echo, stack.bus.tools.record, "
        "stack.bus.tools.replay, stack.bus.tools.video, stack.bus.tools.reset, stack.bus.arm_node, "
        "stack.bus.ik_node, "
        "stack.bus.policy_node; print([m for m in ('torch', 'dartpy', 'pinocchio') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_a_missing_recording_is_a_clear_error(tmp_path: Path) -> None:
    out = tool("replay", str(tmp_path / "nope.mcap"), "--wait", "0")
    assert out.returncode == 2 and "does not exist" in out.stderr
    out = tool("video", str(tmp_path / "x.gif"), "--mcap", str(tmp_path / "nope.mcap"))
    assert out.returncode == 2 and "does not exist" in out.stderr


def test_reset_starts_an_episode_and_waits_for_its_end() -> None:
    with loop(ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=0.5), task=True) as endpoint:
        out = tool("reset", "--seed", "5", "--wait", "--connect", endpoint, "--timeout", "60")
    assert out.returncode == 0, out.stderr
    reply, end = (json.loads(line) for line in out.stdout.strip().splitlines())
    assert reply["seed"] == 5 and end["event"] == "episode_end" and end["episode"] == reply["episode"]


def test_reset_without_an_arm_node_says_so() -> None:
    hub, _ = hub_and_peer()
    assert hub.listen is not None
    with Node("lonely", hub):
        out = tool("reset", "--connect", hub.listen[0])
    assert out.returncode == 2 and "no reply from stack/arm0/srv/reset" in out.stderr
    assert tool("reset", "--seed", "-1").returncode == 2


def test_video_without_frames_writes_nothing_and_says_where_it_looked(tmp_path: Path) -> None:
    hub, _ = hub_and_peer()
    assert hub.listen is not None
    with Node("quiet", hub):
        out = tool("video", str(tmp_path / "none.gif"), "--connect", hub.listen[0], "--duration", "1")
    assert out.returncode == 1 and "no frame arrived on stack/arm0/camera/image" in out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["out"] is None
    assert not (tmp_path / "none.gif").exists()


@pytest.mark.parametrize("args", [("echo", "joint_states"), ("record", "OUT")], ids=["echo", "record"])
def test_a_tool_that_hears_nothing_says_where_it_listens(tmp_path: Path, args: tuple[str, ...]) -> None:
    """A mistyped endpoint or key: one line on stderr instead of a silent wait."""
    hub, _ = hub_and_peer()
    assert hub.listen is not None
    name, *rest = args
    rest = [str(tmp_path / "out.mcap") if a == "OUT" else a for a in rest]
    with Node("quiet", hub):
        out = tool(name, *rest, "--connect", hub.listen[0], "--duration", "4")
    assert out.returncode == 0
    assert f"{name}: nothing on " in out.stderr and hub.listen[0] in out.stderr


def test_a_tool_that_hears_its_key_says_nothing_of_silence(live: str) -> None:
    out = tool("echo", "joint_states", "--connect", live, "--duration", "4")
    assert out.stdout and "nothing on" not in out.stderr
