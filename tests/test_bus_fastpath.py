"""The compiled codecs (stack/bus/_fastpath.c) give exactly what the Python codecs give.

Each codec instance encodes and decodes through its compiled layout; the class's methods are the
Python implementation, which the C code hands everything but the common case. Every outcome is
compared: the bytes, the decoded fields, or the error's type, problem and message.
"""

from __future__ import annotations

import gc
import math
import struct
import subprocess
import sys
import tracemalloc
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.bus import messages as m
from stack.bus.exceptions import MessageError
from stack.drivers.interface import JointState

LIMITS = m.DEFAULT_LIMITS
P_LOW, P_HIGH = LIMITS.position_range
V_LOW, V_HIGH = LIMITS.velocity_range


def python(codec: Any, method: str) -> Callable[[Any], Any]:
    """The Python implementation of one of ``codec``'s methods."""
    return getattr(type(codec), method).__get__(codec)


def result(call: Callable[[Any], Any], argument: Any) -> Any:
    """Everything a caller can see of one call: the value's fields, or the error."""
    try:
        value = call(argument)
    except MessageError as error:
        return ("MessageError", error.problem, str(error))
    except Exception as error:  # the same exception type and text from both
        return (type(error).__name__, str(error))
    if isinstance(value, bytes):
        return value
    seen: dict[str, Any] = {}
    for name, field in vars(value).items():
        if isinstance(field, np.ndarray):
            seen[name] = (field.dtype.str, field.shape, field.tobytes(), field.flags.writeable)
        else:
            seen[name] = (type(field).__name__, struct.pack("<d", field) if type(field) is float else field)
    return type(value).__name__, seen


def test_the_compiled_codecs_are_built_and_in_use() -> None:
    assert m.FASTPATH, "stack/bus/_fastpath.c is not built: run scripts/setup.sh (it needs gcc)"
    for codec in (m.JOINT_STATE, m.JOINT_COMMAND, m.IMAGE):
        assert type(codec.decode).__name__ == "builtin_function_or_method"
        assert type(codec.encode).__name__ == "builtin_function_or_method"


def near(low: float, high: float) -> st.SearchStrategy[float]:
    """In range, at and just beyond its ends, far beyond, NaN and infinities."""
    edges = [low, high, math.nextafter(low, -math.inf), math.nextafter(high, math.inf)]
    return st.one_of(st.floats(low, high), st.sampled_from([*edges, 3 * high, math.nan, math.inf, -math.inf]))


stamps = st.one_of(
    st.floats(0.0, 1e6),
    st.sampled_from([0.0, -0.0, 5e-10, 1.5e-9, 2.5e-9, 2**31 - 1.0, 2**31 - 1e-7, 2.0**31, -1e-9]),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.integers(0, 10),
    st.builds(np.float64, st.floats(0.0, 10.0)),
)
grippers = st.one_of(
    near(-0.1, 1.1), st.integers(-1, 2), st.builds(np.float64, st.floats(0.0, 1.0)), st.just("0.5")
)


def arm_vectors(low: tuple[float, ...], high: tuple[float, ...]) -> st.SearchStrategy[Any]:
    values = st.tuples(*(near(lo, hi) for lo, hi in zip(low[:6], high[:6], strict=True))).map(np.array)
    return st.one_of(
        values,
        values.map(lambda a: np.repeat(a, 2)[::2]),  # strided
        values.map(lambda a: a.astype(">f8")),
        values.map(lambda a: a.astype(np.float32)),
        values.map(list),
        st.builds(np.zeros, st.sampled_from([5, 7, (2, 3)])),
    )


@settings(max_examples=600, deadline=None)
@given(stamps, arm_vectors(P_LOW, P_HIGH), arm_vectors(V_LOW, V_HIGH), grippers)
def test_joint_values_encode_as_in_python(stamp: Any, positions: Any, velocities: Any, gripper: Any) -> None:
    state = JointState(positions, velocities, gripper, stamp)
    command = m.StampedJointCommand(positions, gripper, stamp)
    for codec, value in ((m.JOINT_STATE, state), (m.JOINT_COMMAND, command)):
        assert result(codec.encode, value) == result(python(codec, "encode"), value)


def payload_edits() -> st.SearchStrategy[list[tuple[int, bytes]]]:
    """Byte runs written over a payload: anywhere, or a double or the stamp replaced."""
    doubles = st.floats(allow_nan=True, allow_infinity=True).map(lambda x: struct.pack("<d", x))
    runs = st.one_of(st.binary(min_size=1, max_size=8), doubles)
    return st.lists(st.tuples(st.integers(0, 300), runs), max_size=3)


def in_range(low: tuple[float, ...], high: tuple[float, ...]) -> st.SearchStrategy[tuple[float, ...]]:
    """Each value within its range, often at one of its ends."""
    pairs = zip(low, high, strict=True)
    return st.tuples(*(st.one_of(st.floats(lo, hi), st.sampled_from([lo, hi])) for lo, hi in pairs))


def fields(low: tuple[float, ...], high: tuple[float, ...]) -> st.SearchStrategy[tuple[float, ...]]:
    """All in range (the common case), or each anywhere near its range."""
    pairs = zip(low, high, strict=True)
    return st.one_of(in_range(low, high), st.tuples(*(near(lo, hi) for lo, hi in pairs)))


secs = st.one_of(st.integers(-(2**31), 2**31 - 1), st.sampled_from([-1, 0, 2**31 - 1]))
nanosecs = st.one_of(st.integers(0, 2**32 - 1), st.sampled_from([0, 999_999_999, 1_000_000_000, 2**32 - 1]))


@settings(max_examples=600, deadline=None)
@given(
    fields(P_LOW, P_HIGH),
    fields(V_LOW, V_HIGH),
    secs,
    nanosecs,
    payload_edits(),
    st.integers(-3, 3),
)
def test_joint_payloads_decode_as_in_python(
    q: tuple[float, ...], v: tuple[float, ...], sec: int, nanosec: int, edits: list[Any], resize: int
) -> None:
    """Every field at, within and beyond its bounds, stray bytes anywhere, a few bytes more or less."""
    for codec in (m.JOINT_STATE, m.JOINT_COMMAND):
        layout = codec.layout
        payload = bytearray(layout.template)
        payload[4:12] = struct.pack("<iI", sec, nanosec)
        payload[layout.position_offset : layout.position_offset + 64] = struct.pack("<8d", *q)
        if layout.velocities:
            payload[layout.velocity_offset : layout.velocity_offset + 64] = struct.pack("<8d", *v)
        for at, run in edits:
            payload[at : at + len(run)] = run
        data = bytes(payload[: len(payload) + resize] if resize < 0 else payload + bytes(resize))
        assert result(codec.decode, data) == result(python(codec, "decode"), data)


def refuse(argument: Any) -> Any:
    raise AssertionError(f"handed to the fallback: {argument!r}")


@settings(max_examples=300, deadline=None)
@given(
    in_range(P_LOW, P_HIGH),
    in_range(V_LOW, V_HIGH),
    st.one_of(st.floats(0.0, 2**31 - 1.0, exclude_max=True), st.sampled_from([0.0, 2**31 - 1.0 - 1e-6])),
    st.floats(0.0, 1.0),
)
def test_the_compiled_codecs_take_every_own_payload_themselves(
    q: tuple[float, ...], v: tuple[float, ...], stamp: float, gripper: float
) -> None:
    """Values of the bus's own layout in range, bounds included, never reach the Python fallback."""
    for codec in (m.JOINT_STATE, m.JOINT_COMMAND):
        compiled = codec.compiled(decode_fallback=refuse, encode_fallback=refuse)
        layout = codec.layout
        payload = bytearray(layout.template)
        payload[layout.position_offset : layout.position_offset + 64] = struct.pack("<8d", *q)
        if layout.velocities:
            payload[layout.velocity_offset : layout.velocity_offset + 64] = struct.pack("<8d", *v)
        assert result(compiled.decode, bytes(payload)) == result(python(codec, "decode"), bytes(payload))
        value = (
            JointState(np.array(q[:6]), np.array(v[:6]), gripper, stamp)
            if layout.velocities
            else m.StampedJointCommand(np.array(q[:6]), gripper, stamp)
        )
        assert compiled.encode(value) == python(codec, "encode")(value)


def test_joint_payloads_that_are_not_bytes_decode_as_in_python() -> None:
    own = m.JOINT_STATE.encode(JointState(np.zeros(6), np.zeros(6), 0.5, 1.0))
    for payload in (bytearray(own), memoryview(own), b"", None, 3):
        for codec in (m.JOINT_STATE, m.JOINT_COMMAND):
            assert result(codec.decode, payload) == result(python(codec, "decode"), payload)


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 9),
    st.integers(1, 9),
    st.sampled_from(["rgb8", "mono8", "32FC1", "rgb-f4", "mono-i2", "rgb-strided", "mono-F", "mono->f4"]),
    st.sampled_from(["camera", "", "cam", "é", 7]),
    stamps,
)
def test_images_encode_as_in_python(height: int, width: int, kind: str, frame_id: Any, stamp: Any) -> None:
    base = np.arange(height * width * 3, dtype=np.uint8).reshape(height, width, 3)
    data: Any = {
        "rgb8": base,
        "mono8": base[..., 0].copy(),
        "32FC1": base[..., 0].astype(np.float32) / 10,
        "rgb-f4": base.astype(np.float32),
        "mono-i2": base[..., 0].astype(np.int16),
        "rgb-strided": base[:, ::-1],
        "mono-F": np.asfortranarray(base[..., 0]),
        "mono->f4": base[..., 0].astype(">f4"),
    }[kind]
    codec = m.ImageCodec()
    image = m.CameraImage(data, stamp, frame_id)
    for _ in range(2):  # the second from the compiled codec's cached head
        assert result(codec.encode, image) == result(python(codec, "encode"), image)


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(1, 6),
    st.sampled_from(["rgb8", "mono8", "32FC1"]),
    st.one_of(st.none(), st.tuples(secs, nanosecs)),
    payload_edits(),
    st.integers(-2, 2),
    st.booleans(),
)
def test_image_payloads_decode_as_in_python(
    height: int, width: int, kind: str, time: Any, edits: list[Any], resize: int, checked: bool
) -> None:
    """Frames after a checked one of their size (the compiled path) or without, edited anywhere."""
    base = np.arange(height * width * 3, dtype=np.uint8).reshape(height, width, 3)
    depth = base[..., 0].astype(np.float32) / 10
    data: Any = {"rgb8": base, "mono8": base[..., 0].copy(), "32FC1": depth}[kind]
    compiled, reference = m.ImageCodec(), m.ImageCodec()
    valid = compiled.encode(m.CameraImage(data, 4.0, "cam"))
    if checked:
        for codec in (compiled, reference):
            codec.decode(valid)
    payload = bytearray(valid)
    if time is not None:
        payload[4:12] = struct.pack("<iI", *time)
    for at, run in edits:
        payload[at : at + len(run)] = run
    data_bytes = bytes(payload[: len(payload) + resize] if resize < 0 else payload + bytes(resize))
    assert result(compiled.decode, data_bytes) == result(python(reference, "decode"), data_bytes)


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 9),
    st.integers(1, 9),
    st.booleans(),
    st.text(max_size=8),
    stamps.filter(lambda s: type(s) is float and 0.0 <= s < 2**31 - 1),
)
def test_the_compiled_image_codec_takes_every_own_frame_itself(
    height: int, width: int, colour: bool, frame_id: str, stamp: float
) -> None:
    """After one checked frame, frames of its size and kind never reach the Python fallback."""
    codec = m.ImageCodec()
    rng = np.random.default_rng(height * 10 + width)
    shape = (height, width, 3) if colour else (height, width)
    first, second = (rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(2))
    codec.decode(codec.encode(m.CameraImage(first, 1.0, frame_id)))  # checked, in Python
    compiled = codec.compiled(decode_fallback=refuse, encode_fallback=refuse)
    image = m.CameraImage(second, stamp, frame_id)
    payload = compiled.encode(image)
    assert payload == python(codec, "encode")(image)
    assert result(compiled.decode, payload) == result(python(codec, "decode"), payload)


def test_an_image_layout_that_disagrees_with_its_payload_is_not_trusted() -> None:
    """Whatever the checked layouts hold, the compiled reader never reads beyond the payload."""
    from stack.bus import _fastpath

    codec = m.ImageCodec()
    valid = codec.encode(m.CameraImage(np.zeros((4, 4, 3), np.uint8), 1.0, "cam"))
    codec.decode(valid)
    layout = codec._layouts[len(valid)]
    layouts: dict[int, Any] = {}
    reader = _fastpath.ImageLayouts(
        layouts=layouts,
        value_type=m.CameraImage,
        head_of=m._image_head,
        decode_fallback=lambda payload: "fallback",
        encode_fallback=lambda value: b"",
    )
    layouts[len(valid)] = layout
    assert reader.decode(valid).data.shape == (4, 4, 3)
    for bad in (
        layout._replace(shape=(400, 4, 3)),
        layout._replace(offset=len(valid)),
        layout._replace(offset=3),
        layout._replace(shape=(2**40, 2**40, 3)),
        layout._replace(shape=(-1, 4, 3)),
        layout._replace(shape=(4, 4, "3")),  # type: ignore[arg-type]
        layout._replace(head=b"x"),
        layout._replace(depth=True),  # depth goes through the Python checks
        ("not", "a", "layout"),
    ):
        layouts[len(valid)] = bad
        assert reader.decode(valid) == "fallback", bad


def test_decoded_arrays_keep_their_payload_alive() -> None:
    q = np.linspace(-1.0, 1.0, 6)
    state = m.JOINT_STATE.decode(m.JOINT_STATE.encode(JointState(q, -q, 0.5, 1.0)))
    codec = m.ImageCodec()
    pixels = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    codec.decode(codec.encode(m.CameraImage(pixels, 1.0, "cam")))
    image = codec.decode(codec.encode(m.CameraImage(pixels, 2.0, "cam")))
    gc.collect()
    np.testing.assert_array_equal(state.positions, q)
    np.testing.assert_array_equal(state.velocities, -q)
    np.testing.assert_array_equal(image.data, pixels)
    assert isinstance(state.positions.base, bytes) and isinstance(image.data.base, bytes)


def test_the_compiled_codecs_use_the_codec_limits() -> None:
    tight = m.JointStateCodec(limits=m.Limits(joint_margin=0.0))
    q = np.zeros(6)
    q[0] = P_HIGH[0] - 0.05  # within the default margin, beyond the D-H range
    payload = m.JOINT_STATE.encode(JointState(q, np.zeros(6), 0.5, 1.0))
    assert m.JOINT_STATE.decode(payload).positions[0] == q[0]
    with pytest.raises(MessageError, match="exceed the ranges"):
        tight.decode(payload)


def test_the_compiled_codecs_leak_nothing() -> None:
    """Values, errors and codecs come and go without memory or references left behind."""
    state = JointState(np.linspace(-1.0, 1.0, 6), np.zeros(6), 0.5, 1.0)
    good = m.JOINT_STATE.encode(state)
    bad = good[:-8] + struct.pack("<d", math.nan)
    image = m.CameraImage(np.zeros((8, 8, 3), np.uint8), 1.0, "cam")
    frame = m.IMAGE.encode(image)
    m.IMAGE.decode(frame)

    def churn(n: int) -> None:
        for _ in range(n):
            m.JOINT_STATE.decode(m.JOINT_STATE.encode(state))
            m.IMAGE.decode(m.IMAGE.encode(image))
            with pytest.raises(MessageError):
                m.JOINT_STATE.decode(bad)
            with pytest.raises(AttributeError):
                m.JOINT_STATE.encode(object())  # type: ignore[arg-type]

    churn(200)
    gc.collect()
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    churn(5000)
    gc.collect()
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 64_000, f"{grown} bytes left after 5000 rounds"
    assert sys.getrefcount(good) == sys.getrefcount(frame) == 2, "a payload reference leaked"

    codec = m.JointStateCodec(limits=m.Limits(joint_margin=0.05))
    images = m.ImageCodec()
    refs: list[weakref.ref[Any]] = [weakref.ref(codec), weakref.ref(images)]
    del codec, images
    gc.collect()
    assert all(ref() is None for ref in refs), "a codec and its compiled layout keep each other alive"


def test_a_layout_beyond_its_template_is_refused() -> None:
    """The compiled reader trusts only offsets inside its template, checked once when it is made."""
    from stack.bus import _fastpath

    layout = m.JOINT_STATE.layout
    good: dict[str, Any] = {
        "template": layout.template,
        "runs": layout.runs(),
        "values": ((layout.position_offset, -1.0, 1.0),),
        "positions_at": layout.position_offset,
        "velocities_at": layout.velocity_offset,
        "finger_travel": 0.04,
        "value_type": JointState,
        "names": None,
        "decode_fallback": bytes,
        "encode_fallback": bytes,
    }
    _fastpath.JointLayout(**good)
    size = len(layout.template)
    for change in (
        {"runs": ((size - 2, 4),)},
        {"runs": ((-1, 4),)},
        {"values": ((size - 4, 0.0, 1.0),)},
        {"positions_at": size - 32},
        {"velocities_at": size},
        {"template": b"\x00\x01\x00\x00"},
    ):
        with pytest.raises(ValueError, match=r"outside|at least"):
            _fastpath.JointLayout(**{**good, **change})
    with pytest.raises(TypeError):
        _fastpath.JointLayout(**{**good, "decode_fallback": None})
    reused: Any = _fastpath.JointLayout(**good)
    with pytest.raises(ValueError, match="outside"):
        reused.__init__(**{**good, "runs": ((size - 2, 4),)})  # a failed second __init__ ...
    with pytest.raises(RuntimeError, match="not initialised"):
        reused.decode(layout.template)  # ... leaves nothing half set to read with
    for kind in (_fastpath.JointLayout, _fastpath.ImageLayouts):
        bare: Any = kind.__new__(kind)  # never initialised: refused, not a crash
        with pytest.raises(RuntimeError, match="not initialised"):
            bare.decode(b"")
        with pytest.raises(RuntimeError, match="not initialised"):
            bare.encode(None)


def test_without_the_compiled_part_the_python_codecs_do_everything() -> None:
    """A machine where setup.py could not compile: same values, the Python methods in use."""
    script = """
import sys
sys.modules["stack.bus._fastpath"] = None  # as if not built: the import fails
import numpy as np
from stack.bus import messages as m
from stack.drivers.interface import JointState
state = JointState(np.linspace(-1.0, 1.0, 6), np.zeros(6), 0.5, 2.0)
assert not m.FASTPATH and "decode" not in vars(m.JOINT_STATE)
decoded = m.JOINT_STATE.decode(m.JOINT_STATE.encode(state))
assert decoded.positions.tolist() == state.positions.tolist() and decoded.stamp == 2.0
image = m.CameraImage(np.zeros((4, 4, 3), np.uint8), 1.0)
assert m.IMAGE.decode(m.IMAGE.encode(image)).data.shape == (4, 4, 3)
try:
    m.JOINT_STATE.compiled()
except RuntimeError as error:
    print(error)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "not built: run scripts/setup.sh" in done.stdout
