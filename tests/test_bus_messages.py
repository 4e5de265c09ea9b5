"""The bus's CDR codecs: byte-identical to rosbags, decode foreign layouts, and refuse bad payloads."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from stack.bus import messages as m
from stack.bus.cdr import canonical_stamp, stamp_to_time, time_to_stamp
from stack.bus.exceptions import MessageError, Problem
from stack.drivers.interface import JointState
from stack.robot.dh import JOINT_LIMITS
from stack.robot.urdf import FINGER_TRAVEL

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types

stamps = st.floats(0.0, 1e6, allow_nan=False)
unit = st.floats(0.0, 1.0, allow_nan=False)
frames = st.text(st.characters(min_codepoint=32, max_codepoint=0x2FF), max_size=12)
arm_positions = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=6, max_size=6).map(
    lambda v: np.array(v) * JOINT_LIMITS
)
velocities = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=6, max_size=6).map(np.array)
deltas = st.lists(st.floats(-0.2, 0.2, allow_nan=False), min_size=3, max_size=3).map(np.array)


def header(stamp: float, frame: str) -> Any:
    sec, nanosec = stamp_to_time(stamp)
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
    )


def ros_joint_state(stamp: float, q: Any, gripper: float, v: Any | None, frame: str = "") -> Any:
    finger = gripper * FINGER_TRAVEL
    return T["sensor_msgs/msg/JointState"](
        header=header(stamp, frame),
        name=list(m.WIRE_JOINT_NAMES),
        position=np.concatenate((q, [finger, finger])),
        velocity=np.concatenate((v, [0.0, 0.0])) if v is not None else np.zeros(0),
        effort=np.zeros(0),
    )


def ros_bytes(message: Any, msgtype: str, little_endian: bool = True) -> bytes:
    return bytes(TS.serialize_cdr(message, msgtype, little_endian=little_endian))


def ros_image(
    stamp: float, frame: str, pixels: np.ndarray, encoding: str, step: int | None = None, **kw: Any
) -> Any:
    height, width = pixels.shape[:2]
    raw = np.ascontiguousarray(pixels).view(np.uint8).reshape(height, -1)
    row = raw.shape[1]
    step = step or row
    data = np.zeros((height, step), np.uint8)
    data[:, :row] = raw
    return T["sensor_msgs/msg/Image"](
        header=header(stamp, frame),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=kw.get("is_bigendian", 0),
        step=step,
        data=data.reshape(-1),
    )


# Byte-identical to rosbags, and back ---------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(stamps, arm_positions, velocities, unit)
def test_joint_state_is_rosbags_bytes_and_round_trips(stamp: float, q: Any, v: Any, gripper: float) -> None:
    payload = m.JOINT_STATE.encode(JointState(q, v, gripper, stamp))
    assert payload == ros_bytes(ros_joint_state(stamp, q, gripper, v), m.JointStateCodec.msgtype)
    state = m.JOINT_STATE.decode(payload)
    np.testing.assert_array_equal(state.positions, q)
    np.testing.assert_array_equal(state.velocities, v)
    assert state.gripper == pytest.approx(gripper, abs=1e-15)
    assert state.stamp == canonical_stamp(stamp)


@settings(max_examples=200, deadline=None)
@given(stamps, arm_positions, unit)
def test_joint_command_is_rosbags_bytes_and_round_trips(stamp: float, q: Any, gripper: float) -> None:
    payload = m.JOINT_COMMAND.encode(m.StampedJointCommand(q, gripper, stamp))
    assert payload == ros_bytes(ros_joint_state(stamp, q, gripper, None), m.JointCommandCodec.msgtype)
    command = m.JOINT_COMMAND.decode(payload)
    np.testing.assert_array_equal(command.positions, q)
    assert command.gripper == pytest.approx(gripper, abs=1e-15)
    assert command.stamp == canonical_stamp(stamp)


def test_open_and_closed_gripper_survive_exactly() -> None:
    for gripper in (0.0, 1.0):
        payload = m.JOINT_COMMAND.encode(m.StampedJointCommand(np.zeros(6), gripper, 1.0))
        assert m.JOINT_COMMAND.decode(payload).gripper == gripper


@settings(max_examples=60, deadline=None)
@given(
    stamps,
    frames,
    st.integers(1, 40),
    st.integers(1, 40),
    st.sampled_from(["rgb8", "mono8", "32FC1"]),
    st.data(),
)
def test_image_is_rosbags_bytes_and_round_trips(
    stamp: float, frame: str, height: int, width: int, encoding: str, data: st.DataObject
) -> None:
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    if encoding == "rgb8":
        pixels = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    elif encoding == "mono8":
        pixels = rng.integers(0, 256, (height, width), dtype=np.uint8)
    else:
        pixels = rng.uniform(0.0, 5.0, (height, width)).astype(np.float32)
    payload = m.IMAGE.encode(m.CameraImage(pixels, stamp, frame))
    assert payload == ros_bytes(ros_image(stamp, frame, pixels, encoding), m.ImageCodec.msgtype)
    image = m.IMAGE.decode(payload)
    np.testing.assert_array_equal(image.data, pixels)
    assert image.data.dtype == pixels.dtype
    assert (image.frame_id, image.stamp, image.encoding) == (frame, canonical_stamp(stamp), encoding)


def test_decoded_image_is_a_read_only_view() -> None:
    image = m.IMAGE.decode(m.IMAGE.encode(m.CameraImage(np.zeros((84, 84, 3), np.uint8), 0.5)))
    assert not image.data.flags.writeable
    with pytest.raises(ValueError):
        image.data[0, 0, 0] = 1


@settings(max_examples=100, deadline=None)
@given(stamps, frames, deltas)
def test_cartesian_and_target_are_rosbags_bytes(stamp: float, frame: str, vector: Any) -> None:
    x, y, z = vector.tolist()
    payload = m.CARTESIAN.encode(m.CartesianCommand(vector, stamp, frame))
    expected = T["geometry_msgs/msg/Vector3Stamped"](
        header=header(stamp, frame), vector=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)
    )
    assert payload == ros_bytes(expected, m.CartesianCodec.msgtype)
    np.testing.assert_array_equal(m.CARTESIAN.decode(payload).delta, vector)
    payload = m.TARGET.encode(m.TargetPosition(vector, stamp, frame))
    expected = T["geometry_msgs/msg/PointStamped"](
        header=header(stamp, frame), point=T["geometry_msgs/msg/Point"](x=x, y=y, z=z)
    )
    assert payload == ros_bytes(expected, m.TargetCodec.msgtype)
    assert m.TARGET.decode(payload).frame_id == frame


@given(
    unit, st.booleans(), st.dictionaries(st.text(max_size=5), st.integers() | st.text(max_size=5), max_size=4)
)
def test_small_messages_are_rosbags_bytes(gripper: float, engaged: bool, document: dict[str, Any]) -> None:
    assert m.GRIPPER.encode(gripper) == ros_bytes(
        T["std_msgs/msg/Float64"](data=gripper), m.GripperCodec.msgtype
    )
    assert m.GRIPPER.decode(m.GRIPPER.encode(gripper)) == gripper
    assert m.ESTOP.encode(engaged) == ros_bytes(T["std_msgs/msg/Bool"](data=engaged), m.EstopCodec.msgtype)
    assert m.ESTOP.decode(m.ESTOP.encode(engaged)) is engaged
    payload = m.JSON.encode(document)
    text: Any = TS.deserialize_cdr(payload, m.JsonCodec.msgtype)
    assert text.data.startswith("{")
    assert m.JSON.decode(payload) == document


# Layouts that other ROS 2 publishers produce ---------------------------------------------------------


def test_joint_state_from_a_ros_node_with_frame_efforts_and_shuffled_names() -> None:
    q = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    v = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    order = [7, 3, 0, 6, 5, 1, 4, 2]
    positions = np.concatenate((q, [0.02, 0.02]))[order]
    message = T["sensor_msgs/msg/JointState"](
        header=header(12.5, "base_link"),
        name=[m.WIRE_JOINT_NAMES[i] for i in order],
        position=positions,
        velocity=np.concatenate((v, [0.0, 0.0]))[order],
        effort=np.arange(8.0),
    )
    for little_endian in (True, False):
        state = m.JOINT_STATE.decode(ros_bytes(message, m.JointStateCodec.msgtype, little_endian))
        np.testing.assert_array_equal(state.positions, q)
        np.testing.assert_array_equal(state.velocities, v)
        assert state.gripper == pytest.approx(0.02 / FINGER_TRAVEL)
        assert state.stamp == 12.5


def test_images_with_row_padding_or_big_endian_decode() -> None:
    pixels = np.arange(5 * 7 * 3, dtype=np.uint8).reshape(5, 7, 3)
    padded = ros_bytes(ros_image(1.0, "cam", pixels, "rgb8", step=24), m.ImageCodec.msgtype)
    np.testing.assert_array_equal(m.IMAGE.decode(padded).data, pixels)
    depth = np.linspace(0.5, 3.0, 12, dtype=np.float32).reshape(3, 4)
    big = ros_image(1.0, "cam", depth.astype(">f4"), "32FC1", is_bigendian=1)
    for little_endian in (True, False):
        decoded = m.IMAGE.decode(ros_bytes(big, m.ImageCodec.msgtype, little_endian))
        np.testing.assert_array_equal(decoded.data, depth)
        assert decoded.data.dtype == np.float32


def test_cartesian_command_in_big_endian_decodes() -> None:
    message = T["geometry_msgs/msg/Vector3Stamped"](
        header=header(3.0, "world"), vector=T["geometry_msgs/msg/Vector3"](x=0.01, y=-0.02, z=0.03)
    )
    decoded = m.CARTESIAN.decode(ros_bytes(message, m.CartesianCodec.msgtype, little_endian=False))
    np.testing.assert_array_equal(decoded.delta, [0.01, -0.02, 0.03])


# What a node drops, and why -------------------------------------------------------------------------


def valid_payloads() -> dict[str, bytes]:
    return {
        "joint_state": m.JOINT_STATE.encode(JointState(np.full(6, 0.1), np.zeros(6), 0.5, 1.0)),
        "joint_command": m.JOINT_COMMAND.encode(m.StampedJointCommand(np.full(6, 0.1), 0.5, 1.0)),
        "image": m.IMAGE.encode(m.CameraImage(np.ones((8, 8, 3), np.uint8), 1.0)),
        "cartesian": m.CARTESIAN.encode(m.CartesianCommand(np.array([0.01, 0.0, 0.0]), 1.0)),
        "target": m.TARGET.encode(m.TargetPosition(np.array([0.5, 0.0, 0.1]), 1.0)),
        "gripper": m.GRIPPER.encode(0.5),
        "estop": m.ESTOP.encode(True),
        "json": m.JSON.encode({"seed": 1}),
        "event": m.EVENT.encode({"event": "hold", "reason": "watchdog"}),
    }


@pytest.mark.parametrize("name", sorted(m.CODECS))
def test_every_truncation_is_refused(name: str) -> None:
    payload = valid_payloads()[name]
    for cut in range(len(payload)):
        with pytest.raises(MessageError) as caught:
            m.CODECS[name].decode(payload[:cut])
        assert caught.value.problem in (Problem.DECODE, Problem.SHAPE, Problem.TYPE, Problem.RANGE)


@pytest.mark.parametrize("name", sorted(m.CODECS))
def test_payloads_of_other_types_are_refused(name: str) -> None:
    codec = m.CODECS[name]
    for other, payload in valid_payloads().items():
        if m.CODECS[other].msgtype == codec.msgtype and {name, other} != {"json", "event"}:
            continue  # the same ROS type (joint state vs command, String)
        if {name, other} == {"json", "event"} and name == "json":
            continue  # every event is also a JSON object
        if {name, other} == {"cartesian", "target"}:
            continue  # Vector3Stamped and PointStamped have the same layout; the key tells them apart
        with pytest.raises(MessageError):
            codec.decode(payload)


def joint_payload(
    positions: list[float], names: tuple[str, ...] = m.WIRE_JOINT_NAMES, velocity: list[float] | None = None
) -> bytes:
    message = T["sensor_msgs/msg/JointState"](
        header=header(1.0, ""),
        name=list(names),
        position=np.array(positions, dtype=float),
        velocity=np.array(velocity if velocity is not None else [0.0] * len(names)),
        effort=np.zeros(0),
    )
    return ros_bytes(message, m.JointStateCodec.msgtype)


def short_image() -> bytes:
    """An rgb8 image whose data holds one row fewer than its height says."""
    message = ros_image(1.0, "", np.zeros((4, 4, 3), np.uint8), "rgb8")
    message.data = message.data[:-12]
    return ros_bytes(message, m.ImageCodec.msgtype)


NAN = float("nan")
INF = float("inf")


@pytest.mark.parametrize(
    ("codec", "payload", "problem"),
    [
        (m.JOINT_STATE, joint_payload([0.0, NAN, 0, 0, 0, 0, 0.01, 0.01]), Problem.NAN),
        (
            m.JOINT_STATE,
            joint_payload([0.0, 0, 0, 0, 0, 0, 0.01, 0.01], velocity=[INF] + [0.0] * 7),
            Problem.NAN,
        ),
        (m.JOINT_STATE, joint_payload([0.0, 0, 9.0, 0, 0, 0, 0.01, 0.01]), Problem.RANGE),
        (m.JOINT_STATE, joint_payload([0.0, 0, 0, 0, 0, 0, 0.2, 0.01]), Problem.RANGE),
        (
            m.JOINT_STATE,
            joint_payload([0.0, 0, 0, 0, 0, 0, 0.01, 0.01], velocity=[99.0] + [0.0] * 7),
            Problem.RANGE,
        ),
        (m.JOINT_STATE, joint_payload([0.0] * 6), Problem.SHAPE),
        (m.JOINT_STATE, joint_payload([0.0] * 6, names=m.WIRE_JOINT_NAMES[:6]), Problem.TYPE),
        (m.JOINT_STATE, joint_payload([0.0] * 7, names=(*m.WIRE_JOINT_NAMES[:7],)), Problem.TYPE),
        (m.JOINT_STATE, joint_payload([0.0] * 7, velocity=[0.0] * 8), Problem.SHAPE),
        (m.JOINT_STATE, joint_payload([0.0] * 8, velocity=[]), Problem.SHAPE),
        (m.JOINT_COMMAND, joint_payload([NAN] * 8, velocity=[]), Problem.NAN),
        (m.JOINT_COMMAND, joint_payload([0.0, 0, 0, 0, -4.0, 0, 0.01, 0.01], velocity=[]), Problem.RANGE),
        (m.CARTESIAN, m.CARTESIAN.encode(m.CartesianCommand(np.array([NAN, 0, 0]), 1.0)), Problem.NAN),
        (m.CARTESIAN, m.CARTESIAN.encode(m.CartesianCommand(np.array([2.0, 0, 0]), 1.0)), Problem.RANGE),
        (m.TARGET, m.TARGET.encode(m.TargetPosition(np.array([0, INF, 0]), 1.0)), Problem.NAN),
        (m.GRIPPER, m.GRIPPER.encode(NAN), Problem.NAN),
        (m.GRIPPER, m.GRIPPER.encode(1.5), Problem.RANGE),
        (m.ESTOP, b"\x00\x01\x00\x00\x07", Problem.RANGE),
        (m.IMAGE, m.IMAGE.encode(m.CameraImage(np.full((4, 4), NAN, np.float32), 1.0)), Problem.NAN),
        (m.IMAGE, m.IMAGE.encode(m.CameraImage(np.full((4, 4), -1.0, np.float32), 1.0)), Problem.RANGE),
        (
            m.IMAGE,
            ros_bytes(ros_image(1.0, "", np.zeros((4, 4, 3), np.uint8), "bgr16"), m.ImageCodec.msgtype),
            Problem.TYPE,
        ),
        (
            m.IMAGE,
            ros_bytes(ros_image(1.0, "", np.zeros((4, 4), np.uint8), "rgb8"), m.ImageCodec.msgtype),
            Problem.SHAPE,
        ),
        (m.IMAGE, short_image(), Problem.SHAPE),
        (m.JSON, m.JSON.encode({"a": 1})[:-3] + b"]\x00", Problem.DECODE),
        (m.JSON, ros_bytes(T["std_msgs/msg/String"](data="[1, 2]"), "std_msgs/msg/String"), Problem.TYPE),
        (m.JSON, ros_bytes(T["std_msgs/msg/String"](data='{"x": NaN}'), "std_msgs/msg/String"), Problem.NAN),
        (
            m.JSON,
            ros_bytes(T["std_msgs/msg/String"](data='{"x": 1e999}'), "std_msgs/msg/String"),
            Problem.NAN,
        ),
        (
            m.JSON,
            ros_bytes(
                T["std_msgs/msg/String"](data='{"x": ' + "[" * 5000 + "]" * 5000 + "}"), "std_msgs/msg/String"
            ),
            Problem.DECODE,
        ),
        (m.EVENT, m.JSON.encode({"reason": "x"}), Problem.TYPE),
        (m.JOINT_STATE, b"\x01\x01\x00\x00" + bytes(40), Problem.DECODE),
    ],
)
def test_bad_values_are_refused_with_the_problem(
    codec: m.Codec[Any], payload: bytes, problem: Problem
) -> None:
    with pytest.raises(MessageError) as caught:
        codec.decode(payload)
    assert caught.value.problem is problem
    assert caught.value.detail


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(m.CODECS)), st.binary(max_size=300))
def test_arbitrary_bytes_raise_only_message_error(name: str, payload: bytes) -> None:
    try:
        m.CODECS[name].decode(payload)
    except MessageError:
        pass


@settings(max_examples=500, deadline=None)
@given(st.sampled_from(sorted(m.CODECS)), st.data())
def test_corrupted_payloads_decode_to_checked_values_or_are_refused(name: str, data: st.DataObject) -> None:
    payload = bytearray(valid_payloads()[name])
    for _ in range(data.draw(st.integers(1, 4))):
        payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
    try:
        value = m.CODECS[name].decode(bytes(payload))
    except MessageError:
        return
    # Whatever passes the checks is a value a node can use as it is.
    arrays = [
        getattr(value, f)
        for f in ("positions", "velocities", "delta", "position", "data")
        if hasattr(value, f)
    ]
    for array in arrays:
        assert np.all(np.isfinite(np.asarray(array, dtype=float)))
    if hasattr(value, "positions"):
        assert np.all(np.abs(value.positions) <= JOINT_LIMITS + m.DEFAULT_LIMITS.joint_margin)
        assert 0.0 <= value.gripper <= 1.0
    if hasattr(value, "stamp"):
        assert math.isfinite(value.stamp) and value.stamp >= 0


# The short paths for the bus's own payloads accept exactly what the field-by-field reader accepts ------

LIMITS = m.DEFAULT_LIMITS
POSITION_LOW, POSITION_HIGH = LIMITS.position_range
VELOCITY_LOW, VELOCITY_HIGH = LIMITS.velocity_range


def near_bounds(low: float, high: float) -> st.SearchStrategy[float]:
    """Values in range, at its ends, just beyond them, far beyond, NaN and infinities."""
    edges = [low, high, math.nextafter(low, -math.inf), math.nextafter(high, math.inf)]
    return st.one_of(
        st.floats(low, high),
        st.sampled_from([*edges, 2 * high - low, math.nan, math.inf, -math.inf]),
    )


def outcome(codec: m.Codec[Any], payload: bytes) -> Any:
    """What a node gets from a payload: the decoded fields, or the reason it is dropped."""
    try:
        value = codec.decode(payload)
    except MessageError as error:
        return error.problem
    velocities = getattr(value, "velocities", np.zeros(0))
    return (value.stamp, value.positions.tolist(), velocities.tolist(), value.gripper)


@settings(max_examples=400, deadline=None)
@given(
    stamps,
    st.tuples(*(near_bounds(lo, hi) for lo, hi in zip(POSITION_LOW[:6], POSITION_HIGH[:6], strict=True))),
    st.tuples(*(near_bounds(lo, hi) for lo, hi in zip(VELOCITY_LOW[:6], VELOCITY_HIGH[:6], strict=True))),
    near_bounds(POSITION_LOW[6] / FINGER_TRAVEL, POSITION_HIGH[6] / FINGER_TRAVEL),
)
def test_own_joint_layout_decodes_like_a_foreign_one(
    stamp: float, q: tuple[float, ...], v: tuple[float, ...], gripper: float
) -> None:
    """Our payloads take the one-struct path, a frame id sends the same values field by field."""
    positions, speeds = np.array(q), np.array(v)
    cases: list[tuple[m.Codec[Any], bytes, Any]] = [
        (m.JOINT_STATE, m.JOINT_STATE.encode(JointState(positions, speeds, gripper, stamp)), speeds),
        (m.JOINT_COMMAND, m.JOINT_COMMAND.encode(m.StampedJointCommand(positions, gripper, stamp)), None),
    ]
    for codec, own, velocity in cases:
        foreign = ros_bytes(ros_joint_state(stamp, positions, gripper, velocity, "base"), codec.msgtype)
        assert outcome(codec, own) == outcome(codec, foreign)


def test_own_joint_layout_with_a_bad_stamp_is_refused() -> None:
    payload = bytearray(m.JOINT_STATE.encode(JointState(np.zeros(6), np.zeros(6), 0.5, 1.0)))
    for sec, nanosec in ((-1, 0), (0, 1_000_000_000)):
        payload[4:12] = struct.pack("<iI", sec, nanosec)
        with pytest.raises(MessageError) as caught:
            m.JOINT_STATE.decode(bytes(payload))
        assert caught.value.problem is Problem.RANGE


def test_decoded_joint_arrays_are_read_only_on_every_path() -> None:
    q, v = np.full(6, 0.1), np.full(6, 0.2)
    own = m.JOINT_STATE.encode(JointState(q, v, 0.5, 1.0))
    foreign = ros_bytes(ros_joint_state(1.0, q, 0.5, v, "base"), m.JointStateCodec.msgtype)
    for payload in (own, foreign):
        state = m.JOINT_STATE.decode(payload)
        for array in (state.positions, state.velocities):
            assert array.shape == (6,) and array.dtype == np.float64
            with pytest.raises(ValueError):
                array[0] = 1.0
    # A decoded value goes out again unchanged (the IK node re-publishes what it read).
    assert m.JOINT_STATE.encode(m.JOINT_STATE.decode(own)) == own


def test_values_from_the_short_paths_are_the_constructed_values() -> None:
    """The short decode paths fill the frozen dataclasses directly: the same fields, still frozen."""
    q, v = np.linspace(-1.0, 1.0, 6), np.linspace(0.5, -0.5, 6)
    pixels = np.arange(4 * 3 * 3, dtype=np.uint8).reshape(4, 3, 3)
    images = m.ImageCodec()
    images.decode(images.encode(m.CameraImage(pixels, 1.0, "cam")))  # checked once: next is short
    state, command = JointState(q, v, 1.0, 2.5), m.StampedJointCommand(q, 0.0, 2.5)
    image = m.CameraImage(pixels, 2.5, "cam")
    cases: list[tuple[Any, Any]] = [
        (m.JOINT_STATE.decode(m.JOINT_STATE.encode(state)), state),
        (m.JOINT_COMMAND.decode(m.JOINT_COMMAND.encode(command)), command),
        (images.decode(images.encode(image)), image),
    ]
    for decoded, expected in cases:
        assert type(decoded) is type(expected)
        assert vars(decoded).keys() == vars(expected).keys()
        for name, value in vars(expected).items():
            np.testing.assert_array_equal(getattr(decoded, name), value)
        assert repr(decoded) == repr(expected)
        with pytest.raises(dataclasses.FrozenInstanceError):
            decoded.stamp = 0.0
        assert dataclasses.replace(decoded, stamp=3.0).stamp == 3.0


def test_joint_arrays_of_any_layout_encode_as_rosbags_does() -> None:
    """Strided views, big-endian and float32 arrays, sequences: the bytes of their float64 values."""
    q, v = np.linspace(-1.0, 1.0, 12)[::2], np.linspace(0.5, -0.5, 12)[1::2]
    inputs: list[tuple[Any, Any]] = [(q, v), (q.astype(">f8"), v.astype(np.float32)), (list(q), tuple(v))]
    for positions, velocities in inputs:
        speeds = np.asarray(velocities, np.float64)
        expected = ros_bytes(ros_joint_state(1.5, q, 0.25, speeds), m.JointStateCodec.msgtype)
        assert m.JOINT_STATE.encode(JointState(positions, velocities, 0.25, 1.5)) == expected
        expected = ros_bytes(ros_joint_state(1.5, q, 0.25, None), m.JointCommandCodec.msgtype)
        assert m.JOINT_COMMAND.encode(m.StampedJointCommand(positions, 0.25, 1.5)) == expected


def test_joint_vectors_of_another_shape_are_refused_by_name() -> None:
    """Six numbers per vector or a MessageError naming the vector, also where the counts add up."""
    six = np.zeros(6)
    bad: list[tuple[Any, Any, str]] = [
        (np.zeros(5), six, "joint positions"),
        (np.zeros(7), np.zeros(5), "joint positions"),  # 12 numbers in all, in the wrong places
        (six, np.zeros(7), "joint velocities"),
        (np.zeros((2, 3)), six, "joint positions"),
        (np.float64(0.0), six, "joint positions"),
        (six, [0.0] * 5, "joint velocities"),
    ]
    for positions, velocities, what in bad:
        with pytest.raises(MessageError, match=what) as caught:
            m.JOINT_STATE.encode(JointState(positions, velocities, 0.5, 1.0))
        assert caught.value.problem is Problem.SHAPE
        if what == "joint positions":
            with pytest.raises(MessageError, match=what):
                m.JOINT_COMMAND.encode(m.StampedJointCommand(positions, 0.5, 1.0))
    counts = np.array([0, 1, 0, -1, 0, 1])  # integers encode as their float64 values
    state = m.JOINT_STATE.decode(m.JOINT_STATE.encode(JointState(counts, counts, 0.5, 1.0)))
    np.testing.assert_array_equal(state.positions, counts.astype(np.float64))


def test_a_camera_stream_is_checked_on_every_frame() -> None:
    """After one checked frame, frames of the same size are read by comparison: still checked."""
    codec = m.ImageCodec()
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (6, 5, 3), dtype=np.uint8) for _ in range(3)]
    for i, pixels in enumerate(frames):
        image = codec.decode(codec.encode(m.CameraImage(pixels, 2.0 + i, "cam")))
        np.testing.assert_array_equal(image.data, pixels)
        assert (image.stamp, image.frame_id, image.data.flags.writeable) == (2.0 + i, "cam", False)
    valid = codec.encode(m.CameraImage(frames[0], 2.0, "cam"))
    other = ros_bytes(ros_image(2.0, "cam", frames[0], "bgr8"), m.ImageCodec.msgtype)
    assert len(other) == len(valid)  # same size, other header bytes
    bad_stamp = bytearray(valid)
    bad_stamp[4:8] = struct.pack("<i", -5)
    for payload, problem in ((other, Problem.TYPE), (bytes(bad_stamp), Problem.RANGE)):
        with pytest.raises(MessageError) as caught:
            codec.decode(payload)
        assert caught.value.problem is problem
    depth = np.full((4, 4), 1.5, np.float32)
    assert codec.decode(codec.encode(m.CameraImage(depth, 1.0))).data[0, 0] == 1.5
    depth[2, 1] = np.nan
    with pytest.raises(MessageError) as caught:
        codec.decode(codec.encode(m.CameraImage(depth, 1.0)))
    assert caught.value.problem is Problem.NAN


def test_images_that_are_not_c_contiguous_encode_like_a_copy() -> None:
    pixels = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)[:, ::2]
    payload = m.IMAGE.encode(m.CameraImage(pixels, 1.0))
    assert payload == m.IMAGE.encode(m.CameraImage(np.ascontiguousarray(pixels), 1.0))
    np.testing.assert_array_equal(m.IMAGE.decode(payload).data, pixels)


# Stamps and attachments ---------------------------------------------------------------------------------


@given(stamps)
def test_canonical_stamps_survive_any_number_of_trips(stamp: float) -> None:
    once = canonical_stamp(stamp)
    assert canonical_stamp(once) == once
    assert abs(once - stamp) <= 5e-10 + 1e-15 * stamp
    assert time_to_stamp(*stamp_to_time(once)) == once


@given(st.floats(2.0**31 - 2, 2.0**31 + 1) | st.floats(0.0, 2.0**31 + 1))
def test_stamps_are_rounded_to_the_nanosecond_up_to_the_last_second(stamp: float) -> None:
    nanoseconds = round(stamp * 1e9)
    if nanoseconds < 2**31 * 1_000_000_000:
        assert stamp_to_time(stamp) == divmod(nanoseconds, 1_000_000_000)
    else:
        with pytest.raises(MessageError):
            stamp_to_time(stamp)


@pytest.mark.parametrize(
    ("stamp", "problem"), [(NAN, Problem.NAN), (-1.0, Problem.RANGE), (2.0**31, Problem.RANGE)]
)
def test_times_that_are_not_stamps_are_refused(stamp: float, problem: Problem) -> None:
    with pytest.raises(MessageError) as caught:
        m.CARTESIAN.encode(m.CartesianCommand(np.zeros(3), stamp))
    assert caught.value.problem is problem


def test_attachment_round_trip() -> None:
    assert m.unpack_attachment(m.pack_attachment(7, 1_700_000_000_123_456_789)) == (
        7,
        1_700_000_000_123_456_789,
    )
    assert m.unpack_attachment(None) is None
    assert m.unpack_attachment(b"short") is None


def test_encoding_a_wrong_shape_names_it() -> None:
    with pytest.raises(MessageError, match=r"shape \(5,\)"):
        m.JOINT_COMMAND.encode(m.StampedJointCommand(np.zeros(5), 1.0, 0.0))
    with pytest.raises(MessageError, match="no ROS encoding"):
        m.IMAGE.encode(m.CameraImage(np.zeros((4, 4, 4), np.uint8), 0.0))
