"""What travels on the bus: typed values, encoded as standard ROS 2 messages in CDR.

Each codec turns one Python value into the CDR bytes of a ROS 2 message and back, and checks
everything on the way in: a payload that does not decode, is of another type, has the wrong shape,
holds NaN or a value out of range raises :class:`MessageError` naming the problem. Because the
payloads are plain ROS 2 messages, recordings open in Foxglove and ROS 2 tools, and a ROS 2 bridge
needs no translation. The bytes equal rosbags' ``serialize_cdr`` output (tests/test_bus_messages.py).

Joint states and joint commands are both ``sensor_msgs/msg/JointState`` with the URDF's joint names:
``joint_1`` .. ``joint_6`` [rad] and the two finger joints ``finger_left_joint`` and
``finger_right_joint`` [m] (opening fraction x ``FINGER_TRAVEL``), so that a ROS 2
``robot_state_publisher`` or Foxglove's 3D panel poses the URDF, fingers included, from either.
A command uses ``position`` only (``velocity`` and ``effort`` empty), which is how ROS 2 position
controllers read a JointState; ``trajectory_msgs/JointTrajectoryPoint`` would have neither a header
(the lockstep clock pairs commands to states by stamp) nor names to check the joint order against.

The sequence number and the sender's wall clock travel in the Zenoh attachment
(:func:`pack_attachment`), not in the message, so the ROS 2 payload stays standard.

Decoded arrays (joint positions and velocities, image pixels) are read-only NumPy views of the
payload, or read-only copies where the layout needs reordering.

Speed: every sample is encoded, decoded and checked twice per control step, on a busy machine
where what counts is how little Python runs per sample, so the bus's own layouts take a short
path. A joint state is written as one join of its constant byte runs and its arrays' bytes, and
read with one ``struct`` call and one sweep that compares every field with its lowest and highest
accepted value; an image whose header bytes equal those of an earlier, fully checked frame of the same size
is read after one comparison. Decoded values are filled in without the frozen dataclasses'
``__init__``. Anything else (a ROS 2 node's layout, big endian, a bad sample) goes through the
field-by-field reader, which accepts exactly the same values and names the problem of a bad one
(tests/test_bus_messages.py).

Where the package's C part is built (``stack/bus/_fastpath.c``, compiled at install by setup.py),
the joint state, joint command and image codec instances encode and decode through it: the same
short paths in C, which hand everything else to the class's Python methods. A sample reaches its
process on a cold cache, where each line of Python costs several times what it costs in a loop, so
this takes most of the codec's share out of a round trip (bench/bus.py). The class's methods stay
the reference: tests/test_bus_fastpath.py checks that both give the same bytes, values and errors.
"""

from __future__ import annotations

import abc
import functools
import json
import math
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from operator import le
from typing import Any, ClassVar, Generic, NamedTuple, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from stack.bus.cdr import ENCAPSULATION_LE, CdrReader, CdrWriter, stamp_to_time
from stack.bus.exceptions import MessageError, Problem
from stack.drivers.interface import JointCommand, JointState
from stack.robot.dh import JOINT_LIMITS, JOINT_NAMES
from stack.robot.urdf import FINGER_TRAVEL, JOINT_VELOCITY_LIMITS

try:
    from stack.bus import _fastpath
except ImportError:  # not built (setup.py: no C compiler at install); the Python implementation runs
    _fastpath = None  # type: ignore[assignment]

FASTPATH: bool = _fastpath is not None
"""Whether the joint and image codecs' common case runs in C (``stack/bus/_fastpath.c``, built at install)."""

T = TypeVar("T")

FINGER_JOINTS: tuple[str, str] = ("finger_left_joint", "finger_right_joint")
"""The URDF's prismatic finger joints; each opens by ``gripper x FINGER_TRAVEL`` [m]."""

WIRE_JOINT_NAMES: tuple[str, ...] = (*JOINT_NAMES, *FINGER_JOINTS)
"""Joint names of every JointState on the bus, in this order."""

_ARM = len(JOINT_NAMES)
_JOINTS = len(WIRE_JOINT_NAMES)
_MAX_SEC = 2**31 - 1
_MAX_STAMP = float(_MAX_SEC)
_MAX_NANOSEC = 999_999_999


@dataclass(frozen=True)
class Limits:
    """What a received value may hold; anything beyond is dropped as ``Problem.RANGE``."""

    joint_margin: float = 0.1
    """Accepted excess over the D-H joint ranges [rad]; the driver clips what remains."""
    joint_speed_factor: float = 5.0
    """Accepted joint speed as a multiple of the URDF velocity limits."""
    finger_margin: float = 0.005
    """Accepted finger position beyond 0 .. FINGER_TRAVEL [m]."""
    max_finger_speed: float = 1.0
    """Largest accepted finger speed [m/s]."""
    max_cartesian_step: float = 0.5
    """Largest accepted Cartesian command |delta| [m] (the IK clips to its own, smaller step)."""
    max_target_distance: float = 10.0
    """Largest accepted |target| from the world origin [m]."""
    max_image_side: int = 4096
    """Largest accepted image height or width [px]."""
    max_depth: float = 100.0
    """Largest accepted depth value [m]."""
    max_json_bytes: int = 65536
    """Largest accepted JSON document [bytes]."""

    @functools.cached_property
    def position_range(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(lowest, highest) accepted position per joint of WIRE_JOINT_NAMES, (8,) each [rad], fingers [m]."""
        arm = (JOINT_LIMITS + self.joint_margin).tolist()
        fingers = (-self.finger_margin, FINGER_TRAVEL + self.finger_margin)
        low = (*(-q for q in arm), fingers[0], fingers[0])
        return low, (*arm, fingers[1], fingers[1])

    @functools.cached_property
    def velocity_range(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(lowest, highest) accepted velocity per joint of WIRE_JOINT_NAMES, (8,) each: [rad/s], [m/s]."""
        high = (*(v * self.joint_speed_factor for v in JOINT_VELOCITY_LIMITS), *[self.max_finger_speed] * 2)
        return tuple(-v for v in high), high


DEFAULT_LIMITS = Limits()


ATTACHMENT = struct.Struct("<QQ")
"""Layout of the Zenoh attachment of a sample: sequence number, sender's wall clock [ns]."""


def pack_attachment(seq: int, sent_ns: int) -> bytes:
    """The Zenoh attachment of a sample: sequence number and sender's wall clock [ns], 16 bytes."""
    return ATTACHMENT.pack(seq, sent_ns)


def unpack_attachment(attachment: bytes | None) -> tuple[int, int] | None:
    """(seq, sent_ns) from an attachment, or None when absent or not ours."""
    if attachment is None or len(attachment) != ATTACHMENT.size:
        return None
    seq, sent_ns = ATTACHMENT.unpack(attachment)
    return seq, sent_ns


# Values ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StampedJointCommand(JointCommand):
    """A joint command with the stamp of the joint state it was computed from [s].

    In lockstep mode the arm node executes a command only when its stamp is the current state's.
    """

    stamp: float = 0.0
    """Stamp of the joint state the command answers [s]."""


@dataclass(frozen=True)
class CameraImage:
    """One camera frame: colour (H, W, 3) uint8 ``rgb8``, gray (H, W) uint8 ``mono8``, or depth."""

    data: NDArray[Any]
    """Pixels: (H, W, 3) uint8, (H, W) uint8, or (H, W) float32 depth along the optical axis [m]."""
    stamp: float
    """Time the frame shows [s], the stamp of the joint state published with it."""
    frame_id: str = "camera"
    """The camera's frame name."""

    @property
    def encoding(self) -> str:
        """The ROS image encoding of ``data``: ``rgb8``, ``mono8`` or ``32FC1``."""
        return _image_encoding(self.data.shape, self.data.dtype)


@dataclass(frozen=True)
class CartesianCommand:
    """The policy's move of the end effector for one control step."""

    delta: NDArray[np.float64]
    """Requested TCP displacement (dx, dy, dz), shape (3,) [m], in ``frame_id``."""
    stamp: float
    """Stamp of the camera image the command was computed from [s]."""
    frame_id: str = "world"
    """Frame of ``delta``."""


@dataclass(frozen=True)
class TargetPosition:
    """Where the object to grasp is."""

    position: NDArray[np.float64]
    """Object centre (x, y, z), shape (3,) [m], in ``frame_id``."""
    stamp: float
    """Time of the reading [s]."""
    frame_id: str = "world"
    """Frame of ``position``."""


# Codecs ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Codec(abc.ABC, Generic[T]):
    """Turns values of one kind into one ROS 2 message type's CDR payload and back.

    A subclass implements ``encode`` and ``_decode``; ``decode`` adds the guarantee that nothing
    but :class:`MessageError` comes out of a bad payload. A codec with a short path for the bus's
    own payloads overrides ``decode`` to try it first and hands anything else to this one; one
    with a C part (``_compile``) encodes and decodes through it where it is built, the class's
    methods taking what it hands on.
    """

    name: ClassVar[str]
    """Key in :data:`CODECS`, named by ``stack.bus.keys.TOPICS``."""
    msgtype: ClassVar[str]
    """ROS 2 message type, for example ``sensor_msgs/msg/JointState``."""
    limits: Limits = field(default=DEFAULT_LIMITS)
    """Ranges accepted on decode."""

    def __post_init__(self) -> None:
        # Where built, this instance's encode and decode are the C part's methods (see compiled).
        if _fastpath is not None and (compiled := self._compile(*self._python_methods())) is not None:
            object.__setattr__(self, "decode", compiled.decode)
            object.__setattr__(self, "encode", compiled.encode)

    def _python_methods(self) -> tuple[Callable[[bytes], T], Callable[[T], bytes]]:
        return type(self).decode.__get__(self), type(self).encode.__get__(self)

    def _compile(self, decode_fallback: Callable[[bytes], T], encode_fallback: Callable[[T], bytes]) -> Any:
        """The C part for this codec's own layouts, None for a codec without one."""
        return None

    def compiled(
        self,
        decode_fallback: Callable[[bytes], T] | None = None,
        encode_fallback: Callable[[T], bytes] | None = None,
    ) -> Any:
        """The codec's C part: ``decode(payload)`` and ``encode(value)``, as the class's methods.

        What is not of its layouts goes to the fallbacks, by default the class's Python methods.

        Raises:
            RuntimeError: where the C part is not built, or the codec has none.
        """
        if _fastpath is None:
            raise RuntimeError("stack/bus/_fastpath.c is not built: run scripts/setup.sh (it needs gcc)")
        python_decode, python_encode = self._python_methods()
        compiled = self._compile(decode_fallback or python_decode, encode_fallback or python_encode)
        if compiled is None:
            raise RuntimeError(f"{type(self).__name__} has no C part; its own methods do all the work")
        return compiled

    @abc.abstractmethod
    def encode(self, value: T) -> bytes:
        """CDR payload of ``value``.

        Raises:
            MessageError: when ``value`` has the wrong shape or type, or a stamp that is not a time.
        """

    @abc.abstractmethod
    def _decode(self, payload: bytes) -> T:
        """The value of a payload; raises MessageError for anything it cannot accept."""

    def decode(self, payload: bytes) -> T:
        """The value of a CDR payload, checked.

        Raises:
            MessageError: the payload does not decode, is another type, has the wrong shape,
                holds NaN or infinity, or a value out of :attr:`limits`.
        """
        try:
            return self._decode(payload)
        except MessageError:
            raise
        except (ValueError, TypeError, IndexError, OverflowError, struct.error) as error:
            raise MessageError(Problem.DECODE, f"{self.msgtype} does not decode: {error}") from None


def _vector(values: Any, size: int, what: str) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (size,):
        raise MessageError(Problem.SHAPE, f"{what} has shape {array.shape}, expected ({size},)")
    return array


_F64_LE = np.dtype("<f8")


def _read_only(values: tuple[float, ...]) -> NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


_NO_VELOCITIES = _read_only(())
_frombuffer = np.frombuffer
_new = object.__new__
_PACK_FINGERS = struct.Struct("<2d").pack
_STILL_FINGERS = bytes(16)
"""The two finger velocities of a joint state, 0.0 each."""
_join: Callable[[Iterable[Any]], bytes] = b"".join
"""Joins bytes and C-contiguous arrays (their buffers) into one payload, one copy of each part."""


def _within(values: tuple[Any, ...], low: tuple[Any, ...], high: tuple[Any, ...]) -> bool:
    """Whether ``low[i] <= values[i] <= high[i]`` for every i (NaN fails every comparison)."""
    return all(map(le, low, values)) and all(map(le, values, high))


# Joint states and commands ---------------------------------------------------------------------


class _JointLayout:
    """The one layout of the bus's own JointState payloads, written in one join, read in one call.

    Every JointState this module writes has an empty frame id, the names of
    :data:`WIRE_JOINT_NAMES` and no efforts (a command no velocities either): one template whose
    stamp and values change. The codecs write it by joining :attr:`constants` with the stamp and
    the values; one ``struct`` unpacks it as ``(encapsulation, sec, nanosec, names, position x 8,
    [velocity count, velocity x 8,] tail)``, the constant runs as ``bytes``. Any other layout, such
    as a ROS 2 node's with a frame id or reordered names, is left to the field-by-field reader.
    """

    POSITION = 4
    """Index of the first position in the unpacked fields."""

    def __init__(self, velocities: bool) -> None:
        writer = CdrWriter()
        writer.header(0.0, "")
        writer.string_sequence(WIRE_JOINT_NAMES)
        writer.u32(_JOINTS)
        writer.align(8)
        start = len(ENCAPSULATION_LE) + 8  # after the stamp
        constants = [bytes(writer.buffer[start:])]
        writer.buffer += bytes(8 * _JOINTS)
        if velocities:
            mark = len(writer.buffer)
            writer.u32(_JOINTS)
            writer.align(8)
            constants.append(bytes(writer.buffer[mark:]))
            writer.buffer += bytes(8 * _JOINTS)
        mark = len(writer.buffer)
        writer.u32(0)  # effort (and a command's velocity) count
        if not velocities:
            writer.u32(0)
        constants.append(bytes(writer.buffer[mark:]))
        self.template = bytes(writer.buffer)
        """A whole payload of this layout: stamp 0, every value 0.0."""
        values = f"{_JOINTS}d"
        self.struct = struct.Struct("<4siI" + values.join(f"{len(c)}s" for c in constants))
        assert self.struct.size == len(writer.buffer), "joint layout template and format disagree"
        self.constants = tuple(constants)
        """The constant runs: after the stamp, [after the positions,] after the last values."""
        self.velocities = velocities
        self.position_offset = start + len(constants[0])
        """Byte offset of the first position in the payload."""
        self.velocity_offset = self.position_offset + 8 * _JOINTS + len(constants[1]) if velocities else 0
        """Byte offset of the first velocity in the payload (0: a command has none)."""

    def runs(self) -> tuple[tuple[int, int], ...]:
        """(offset, length) of each constant byte run: the encapsulation header and :attr:`constants`."""
        head, *rest = self.constants
        ends = (self.position_offset, self.velocity_offset)[: len(rest)]
        after = ((end + 8 * _JOINTS, len(run)) for end, run in zip(ends, rest, strict=True))
        return ((0, len(ENCAPSULATION_LE)), (_START.size, len(head)), *after)

    def bounds(self, limits: Limits) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """Lowest and highest accepted unpacked fields: a constant's low and high are the constant."""
        head, *rest = self.constants
        (p_low, p_high), (v_low, v_high) = limits.position_range, limits.velocity_range
        if self.velocities:
            low = (ENCAPSULATION_LE, 0, 0, head, *p_low, rest[0], *v_low, rest[1])
            high = (ENCAPSULATION_LE, _MAX_SEC, _MAX_NANOSEC, head, *p_high, rest[0], *v_high, rest[1])
        else:
            low = (ENCAPSULATION_LE, 0, 0, head, *p_low, rest[0])
            high = (ENCAPSULATION_LE, _MAX_SEC, _MAX_NANOSEC, head, *p_high, rest[0])
        return low, high


def _read_joints(payload: bytes) -> tuple[float, tuple[float, ...], tuple[float, ...]]:
    """(stamp, positions (8,), velocities (8,) or ()) of a JointState with the arm's joints, any layout.

    The values are in the order of WIRE_JOINT_NAMES; shapes and names are checked, values not.
    """
    reader = CdrReader(payload, JointStateCodec.msgtype)
    stamp, _ = reader.header()
    names = reader.string_sequence("name")
    position = reader.f64_tuple("position")
    velocity = reader.f64_tuple("velocity")
    effort = reader.f64_tuple("effort")
    reader.finish()
    count = len(names)
    if len(position) != count:
        raise MessageError(Problem.SHAPE, f"{len(position)} positions for {count} joint names")
    if len(velocity) not in (0, count):
        raise MessageError(Problem.SHAPE, f"{len(velocity)} velocities for {count} joint names")
    if len(effort) not in (0, count):
        raise MessageError(Problem.SHAPE, f"{len(effort)} efforts for {count} joint names")
    if names != WIRE_JOINT_NAMES:
        if sorted(names) != sorted(WIRE_JOINT_NAMES):
            raise MessageError(
                Problem.TYPE, f"joint names {list(names)} are not the arm's {list(WIRE_JOINT_NAMES)}"
            )
        order = [names.index(name) for name in WIRE_JOINT_NAMES]
        position = tuple(position[i] for i in order)
        velocity = tuple(velocity[i] for i in order) if velocity else velocity
    return stamp, position, velocity


def _check_joints(position: tuple[float, ...], velocity: tuple[float, ...], limits: Limits) -> None:
    """Raise naming the first bad value: NaN, a joint or finger out of range, an implausible speed."""
    if not all(map(math.isfinite, position)):
        raise MessageError(Problem.NAN, f"joint positions hold NaN or infinity: {list(position)}")
    low, high = limits.position_range
    if not _within(position[:_ARM], low[:_ARM], high[:_ARM]):
        raise MessageError(
            Problem.RANGE,
            f"joint positions {[round(q, 4) for q in position[:_ARM]]} rad exceed the ranges "
            f"±{[round(b, 3) for b in high[:_ARM]]}",
        )
    if not _within(position, low, high):
        raise MessageError(
            Problem.RANGE, f"finger positions {position[_ARM:]} m outside 0 .. {FINGER_TRAVEL} m"
        )
    if velocity and not _within(velocity, *limits.velocity_range):
        if not all(map(math.isfinite, velocity)):
            raise MessageError(Problem.NAN, f"joint velocities hold NaN or infinity: {list(velocity)}")
        raise MessageError(
            Problem.RANGE, f"joint velocities {[round(v, 3) for v in velocity[:_ARM]]} rad/s implausible"
        )


def _gripper(left: float, right: float) -> float:
    """Opening 0 (closed) .. 1 (open) of the two finger positions [m]."""
    opening = (left + right) / 2.0 / FINGER_TRAVEL
    # min(max(opening, 0.0), 1.0), as the joint codecs' short paths write it inline.
    return 0.0 if opening < 0.0 else 1.0 if opening > 1.0 else opening


_START = struct.Struct("<4siI")
"""The first 12 bytes of a message with a header: encapsulation header and stamp (sec, nanosec)."""
_PACK_START = _START.pack
_UNPACK_START = _START.unpack_from


def _payload_start(stamp: float) -> bytes:
    """The first 12 bytes of a little-endian payload with a header stamped ``stamp`` [s].

    Raises:
        MessageError: for a stamp that is not a time (see ``stamp_to_time``).
    """
    if 0.0 <= stamp < _MAX_STAMP:  # stamp_to_time's common case, inline
        return _PACK_START(ENCAPSULATION_LE, *divmod(round(stamp * 1e9), 1_000_000_000))
    return _PACK_START(ENCAPSULATION_LE, *stamp_to_time(stamp))


def _arm_vector(values: Any, what: str) -> NDArray[np.float64]:
    """``values`` as a little-endian float64 (6,) array; raises MessageError for another shape."""
    return _vector(values, _ARM, what).astype(_F64_LE, copy=False)


_LEFT, _RIGHT = _JointLayout.POSITION + _ARM, _JointLayout.POSITION + _ARM + 1
"""Where the finger positions sit in the unpacked fields of :class:`_JointLayout`."""


@dataclass(frozen=True)
class _JointCodec(Codec[T]):
    """``sensor_msgs/msg/JointState`` in the bus's layout, any layout in; arrays come read-only.

    A payload in the bus's own layout whose every field lies within :meth:`_JointLayout.bounds`
    is taken at once, its arrays views of the payload; any other goes through the field-by-field
    reader and the named checks, which accept exactly the same values.
    """

    msgtype: ClassVar[str] = "sensor_msgs/msg/JointState"
    layout: ClassVar[_JointLayout]
    value_type: ClassVar[type]
    names: ClassVar[tuple[str, ...] | None]
    """The value's ``names`` field, None where it has none."""

    def _compile(self, decode_fallback: Callable[[bytes], T], encode_fallback: Callable[[T], bytes]) -> Any:
        assert _fastpath is not None
        layout = self.layout
        p_low, p_high = self.limits.position_range
        values = [(layout.position_offset + 8 * i, p_low[i], p_high[i]) for i in range(_JOINTS)]
        if layout.velocities:
            v_low, v_high = self.limits.velocity_range
            values += [(layout.velocity_offset + 8 * i, v_low[i], v_high[i]) for i in range(_JOINTS)]
        return _fastpath.JointLayout(
            template=layout.template,
            runs=layout.runs(),
            values=tuple(values),
            positions_at=layout.position_offset,
            velocities_at=layout.velocity_offset,
            finger_travel=FINGER_TRAVEL,
            value_type=self.value_type,
            names=self.names,
            decode_fallback=decode_fallback,
            encode_fallback=encode_fallback,
        )

    @functools.cached_property
    def _fixed(self) -> tuple[int, Any, tuple[Any, ...], tuple[Any, ...], int, int]:
        """(payload size, unpack, lowest fields, highest fields, position and velocity offsets)."""
        layout = self.layout
        low, high = layout.bounds(self.limits)
        return (
            layout.struct.size,
            layout.struct.unpack,
            low,
            high,
            layout.position_offset,
            layout.velocity_offset,
        )

    @abc.abstractmethod
    def _value(
        self, stamp: float, positions: NDArray[np.float64], velocities: NDArray[np.float64], gripper: float
    ) -> T:
        """The value of checked parts: arm positions (6,) [rad], velocities (6,) [rad/s] or (0,)."""

    def _decode(self, payload: bytes) -> T:
        stamp, position, velocity = _read_joints(payload)
        if self.layout.velocities and not velocity:
            raise MessageError(Problem.SHAPE, f"0 velocities for {_JOINTS} joint names")
        _check_joints(position, velocity, self.limits)
        return self._value(
            stamp,
            _read_only(position[:_ARM]),
            _read_only(velocity[:_ARM]) if velocity else _NO_VELOCITIES,
            _gripper(position[_ARM], position[_ARM + 1]),
        )


@dataclass(frozen=True)
class JointStateCodec(_JointCodec[JointState]):
    """The arm's measured state as ``sensor_msgs/msg/JointState`` (finger velocities read 0)."""

    name: ClassVar[str] = "joint_state"
    layout: ClassVar[_JointLayout] = _JointLayout(velocities=True)
    value_type: ClassVar[type] = JointState
    names: ClassVar[tuple[str, ...] | None] = JOINT_NAMES

    def encode(self, value: JointState) -> bytes:
        # The bus's own layout, one join: this runs for every joint state sent.
        start = _payload_start(value.stamp)
        finger = float(value.gripper) * FINGER_TRAVEL
        positions, velocities = value.positions, value.velocities
        # The usual little-endian float64 (6,) arrays go in as their bytes (the IEEE bits that
        # struct's "<d" writes); anything else is converted or named.
        if type(positions) is not np.ndarray or positions.dtype is not _F64_LE or positions.shape != (_ARM,):
            positions = _arm_vector(positions, "joint positions")
        if (
            type(velocities) is not np.ndarray
            or velocities.dtype is not _F64_LE
            or velocities.shape != (_ARM,)
        ):
            velocities = _arm_vector(velocities, "joint velocities")
        head, middle, tail = self.layout.constants
        fingers = _PACK_FINGERS(finger, finger)
        # tobytes, not the arrays' buffers: 2-6 us less per round trip on a cold CPU (bench/bus.py).
        return _join(
            (start, head, positions.tobytes(), fingers, middle, velocities.tobytes(), _STILL_FINGERS, tail)
        )

    def decode(self, payload: bytes) -> JointState:
        # The bus's own layout, inline: this runs for every joint state received. The value is
        # filled in directly: the frozen dataclass's __init__, one object.__setattr__ per field,
        # would take a third of the decode (tests/test_bus_messages.py checks the result's fields).
        size, unpack, low, high, at_positions, at_velocities = self._fixed
        if len(payload) == size:
            fields = unpack(payload)
            if all(map(le, low, fields)) and all(map(le, fields, high)):
                state = _new(JointState)
                values = state.__dict__
                values["positions"] = _frombuffer(payload, _F64_LE, _ARM, at_positions)
                values["velocities"] = _frombuffer(payload, _F64_LE, _ARM, at_velocities)
                gripper = (fields[_LEFT] + fields[_RIGHT]) / 2.0 / FINGER_TRAVEL  # as _gripper
                values["gripper"] = 0.0 if gripper < 0.0 else 1.0 if gripper > 1.0 else gripper
                values["stamp"] = (fields[1] * 1_000_000_000 + fields[2]) / 1e9
                values["names"] = JOINT_NAMES
                return state
        return super().decode(payload)

    def _value(
        self, stamp: float, positions: NDArray[np.float64], velocities: NDArray[np.float64], gripper: float
    ) -> JointState:
        return JointState(positions, velocities, gripper, stamp)


@dataclass(frozen=True)
class JointCommandCodec(_JointCodec[StampedJointCommand]):
    """A position set-point as ``sensor_msgs/msg/JointState`` (positions only)."""

    name: ClassVar[str] = "joint_command"
    layout: ClassVar[_JointLayout] = _JointLayout(velocities=False)
    value_type: ClassVar[type] = StampedJointCommand
    names: ClassVar[tuple[str, ...] | None] = None

    def encode(self, value: StampedJointCommand) -> bytes:
        # As JointStateCodec.encode, for every joint command sent.
        start = _payload_start(value.stamp)
        finger = float(value.gripper) * FINGER_TRAVEL
        positions = value.positions
        if type(positions) is not np.ndarray or positions.dtype is not _F64_LE or positions.shape != (_ARM,):
            positions = _arm_vector(positions, "joint positions")
        head, tail = self.layout.constants
        fingers = _PACK_FINGERS(finger, finger)
        return _join((start, head, positions.tobytes(), fingers, tail))

    def decode(self, payload: bytes) -> StampedJointCommand:
        # As JointStateCodec.decode, for every joint command received.
        size, unpack, low, high, at_positions, _ = self._fixed
        if len(payload) == size:
            fields = unpack(payload)
            if all(map(le, low, fields)) and all(map(le, fields, high)):
                command = _new(StampedJointCommand)
                values = command.__dict__
                values["positions"] = _frombuffer(payload, _F64_LE, _ARM, at_positions)
                gripper = (fields[_LEFT] + fields[_RIGHT]) / 2.0 / FINGER_TRAVEL  # as _gripper
                values["gripper"] = 0.0 if gripper < 0.0 else 1.0 if gripper > 1.0 else gripper
                values["stamp"] = (fields[1] * 1_000_000_000 + fields[2]) / 1e9
                return command
        return super().decode(payload)

    def _value(
        self, stamp: float, positions: NDArray[np.float64], velocities: NDArray[np.float64], gripper: float
    ) -> StampedJointCommand:
        return StampedJointCommand(positions, gripper, stamp)


# Images ----------------------------------------------------------------------------------------

_IMAGE_FORMATS: dict[str, tuple[np.dtype[Any], int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "mono8": (np.dtype(np.uint8), 1),
    "32FC1": (np.dtype(np.float32), 1),
}
"""ROS encoding -> (element type, channels)."""


def _image_encoding(shape: tuple[int, ...], dtype: np.dtype[Any]) -> str:
    if dtype == np.uint8 and len(shape) == 3 and shape[2] == 3:
        return "rgb8"
    if dtype == np.uint8 and len(shape) == 2:
        return "mono8"
    if dtype == np.float32 and len(shape) == 2:
        return "32FC1"
    raise MessageError(
        Problem.TYPE,
        f"image of dtype {dtype} and shape {shape} has no ROS encoding here; send (H, W, 3) "
        "uint8 (rgb8), (H, W) uint8 (mono8) or (H, W) float32 depth [m] (32FC1)",
    )


@functools.lru_cache(maxsize=64)
def _image_head(frame_id: str, shape: tuple[int, ...], dtype: np.dtype[Any]) -> bytes:
    """An Image payload's bytes after the stamp and before the pixels (the same for every frame).

    Raises:
        MessageError: (``Problem.TYPE``) for pixels with no ROS encoding here.
    """
    encoding = _image_encoding(shape, dtype)
    height, width = shape[:2]
    step = width * dtype.itemsize * _IMAGE_FORMATS[encoding][1]
    writer = CdrWriter()
    writer.header(0.0, frame_id)
    writer.u32(height)
    writer.u32(width)
    writer.string(encoding)
    writer.u8(0)  # is_bigendian
    writer.u32(step)
    writer.u32(step * height)
    return bytes(writer.buffer[_START.size :])


class _ImageFields(NamedTuple):
    """An Image payload as read field by field; the pixels are ``size`` bytes from ``offset``."""

    stamp: float
    frame_id: str
    height: int
    width: int
    encoding: str
    big_endian: int
    step: int
    offset: int
    size: int


def _read_image(payload: bytes) -> _ImageFields:
    reader = CdrReader(payload, ImageCodec.msgtype)
    stamp, frame_id = reader.header()
    height = reader.u32("height")
    width = reader.u32("width")
    encoding = reader.string("encoding")
    big_endian = reader.u8("is_bigendian")
    step = reader.u32("step")
    count = len(reader.u8_sequence("data"))
    reader.finish()
    return _ImageFields(stamp, frame_id, height, width, encoding, big_endian, step, reader.pos - count, count)


class _ImageLayout(NamedTuple):
    """What a fully checked frame's bytes 12 .. ``offset`` (all but the stamp and pixels) say."""

    head: bytes
    offset: int
    dtype: np.dtype[Any]
    shape: tuple[int, ...]
    frame_id: str
    depth: bool


_LAYOUTS_KEPT = 16


@dataclass(frozen=True)
class ImageCodec(Codec[CameraImage]):
    """Camera frames as ``sensor_msgs/msg/Image``; decoded pixels are a read-only view of the payload.

    A camera stream's frames differ in stamp and pixels only: once a frame is fully checked, a
    frame of the same size whose bytes between the two are the same is read without parsing.
    """

    name: ClassVar[str] = "image"
    msgtype: ClassVar[str] = "sensor_msgs/msg/Image"

    def _compile(
        self,
        decode_fallback: Callable[[bytes], CameraImage],
        encode_fallback: Callable[[CameraImage], bytes],
    ) -> Any:
        # A frame of no checked layout, a depth frame (its values are checked in Python) and
        # pixels that are not a C-contiguous array go to the fallbacks.
        assert _fastpath is not None
        return _fastpath.ImageLayouts(
            layouts=self._layouts,
            value_type=CameraImage,
            head_of=_image_head,
            decode_fallback=decode_fallback,
            encode_fallback=encode_fallback,
        )

    @functools.cached_property
    def _layouts(self) -> dict[int, _ImageLayout]:
        """Payload size [bytes] -> layout of the last fully checked little-endian frame of that size."""
        return {}

    def encode(self, value: CameraImage) -> bytes:
        data = value.data
        head = _image_head(value.frame_id, data.shape, data.dtype)
        start = _payload_start(value.stamp)
        # One copy of the pixels: join writes them straight from the array into the payload.
        try:
            return _join((start, head, data))
        except TypeError:  # not C-contiguous
            return _join((start, head, np.ascontiguousarray(data)))

    def decode(self, payload: bytes) -> CameraImage:
        # A frame like the last checked one of its size, inline: this runs for every frame received.
        layout = self._layouts.get(len(payload))
        if layout is not None:
            head, offset, dtype, shape, frame_id, depth = layout
            if payload.startswith(head, _START.size):
                encapsulation, sec, nanosec = _UNPACK_START(payload)
                if encapsulation == ENCAPSULATION_LE and sec >= 0 and nanosec <= _MAX_NANOSEC:
                    pixels = np.ndarray(shape, dtype, payload, offset)
                    if depth:
                        self._check_depth(pixels)
                    # Filled in directly, as JointStateCodec.decode does.
                    image = _new(CameraImage)
                    values = image.__dict__
                    values["data"] = pixels
                    values["stamp"] = (sec * 1_000_000_000 + nanosec) / 1e9
                    values["frame_id"] = frame_id
                    return image
        return super().decode(payload)

    def _decode(self, payload: bytes) -> CameraImage:
        stamp, frame_id, height, width, encoding, big_endian, step, offset, count = _read_image(payload)
        if encoding not in _IMAGE_FORMATS:
            raise MessageError(
                Problem.TYPE,
                f"image encoding {encoding!r} not supported; use one of {sorted(_IMAGE_FORMATS)}",
            )
        dtype, channels = _IMAGE_FORMATS[encoding]
        side = self.limits.max_image_side
        if not (0 < height <= side and 0 < width <= side):
            raise MessageError(Problem.SHAPE, f"image size {width}x{height} outside 1 .. {side} px")
        row = width * channels * dtype.itemsize
        if step < row or count != step * height:
            raise MessageError(
                Problem.SHAPE,
                f"{encoding} image {width}x{height} with step {step} needs {step * height} bytes "
                f"(step >= {row}), got {count}",
            )
        if big_endian > 1:
            raise MessageError(Problem.DECODE, f"is_bigendian is {big_endian}, expected 0 or 1")
        shape = (height, width, 3) if channels == 3 else (height, width)
        element = dtype.newbyteorder(">" if big_endian else "<")
        rows = np.frombuffer(payload, np.uint8, count, offset).reshape(height, step)[:, :row]
        if step != row or element != dtype:
            pixels = np.ascontiguousarray(rows).view(element).astype(dtype).reshape(shape)
        else:
            pixels = rows.view(dtype).reshape(shape)
        if encoding == "32FC1":
            self._check_depth(pixels)
        if step == row and element == dtype and payload.startswith(ENCAPSULATION_LE):
            layouts = self._layouts
            if len(layouts) >= _LAYOUTS_KEPT:
                layouts.clear()
            head = payload[_START.size : offset]
            layouts[len(payload)] = _ImageLayout(head, offset, dtype, shape, frame_id, encoding == "32FC1")
        return CameraImage(data=pixels, stamp=stamp, frame_id=frame_id)

    def _check_depth(self, pixels: NDArray[np.float32]) -> None:
        # min and max propagate NaN and show infinities: two passes check everything.
        low, high = float(pixels.min()), float(pixels.max())
        if not (math.isfinite(low) and math.isfinite(high)):
            raise MessageError(Problem.NAN, "depth image holds NaN or infinity; send metric depth [m]")
        if low < 0.0 or high > self.limits.max_depth:
            raise MessageError(
                Problem.RANGE, f"depth {low:.3f} .. {high:.3f} m outside 0 .. {self.limits.max_depth} m"
            )


# Stamped vectors -------------------------------------------------------------------------------


class _Stamped(Protocol):
    @property
    def stamp(self) -> float: ...

    @property
    def frame_id(self) -> str: ...


S = TypeVar("S", bound=_Stamped)


@dataclass(frozen=True)
class _StampedVectorCodec(Codec[S]):
    """A header and three float64 (``Vector3Stamped``, ``PointStamped``), finite and not too long.

    A subclass names its value type (fields: the vector, ``stamp``, ``frame_id``, in this order),
    the vector's field and the :class:`Limits` field that bounds its length.
    """

    value_type: ClassVar[type[Any]]
    vector_field: ClassVar[str]
    limit_field: ClassVar[str]
    what: ClassVar[str]
    """What the vector is, for error messages."""
    fix: ClassVar[str]
    """How to fix a vector that is too long."""

    def encode(self, value: S) -> bytes:
        writer = CdrWriter()
        writer.header(value.stamp, value.frame_id)
        writer.f64x3(_vector(getattr(value, self.vector_field), 3, self.what))
        return writer.payload()

    def _decode(self, payload: bytes) -> S:
        reader = CdrReader(payload, self.msgtype)
        stamp, frame_id = reader.header()
        vector = reader.f64x3("vector")
        reader.finish()
        if not np.all(np.isfinite(vector)):
            raise MessageError(Problem.NAN, f"{self.what} holds NaN or infinity: {vector.tolist()}")
        norm, limit = math.hypot(*vector.tolist()), getattr(self.limits, self.limit_field)
        if norm > limit:
            raise MessageError(Problem.RANGE, f"{self.what} of {norm:.3f} m exceeds {limit} m; {self.fix}")
        value: S = self.value_type(vector, stamp, frame_id)
        return value


@dataclass(frozen=True)
class CartesianCodec(_StampedVectorCodec[CartesianCommand]):
    """The policy's TCP step as ``geometry_msgs/msg/Vector3Stamped`` [m]."""

    name: ClassVar[str] = "cartesian"
    msgtype: ClassVar[str] = "geometry_msgs/msg/Vector3Stamped"
    value_type = CartesianCommand
    vector_field = "delta"
    limit_field = "max_cartesian_step"
    what = "Cartesian command"
    fix = "send the step for one control period [m]"


@dataclass(frozen=True)
class TargetCodec(_StampedVectorCodec[TargetPosition]):
    """The object's position as ``geometry_msgs/msg/PointStamped`` [m]."""

    name: ClassVar[str] = "target"
    msgtype: ClassVar[str] = "geometry_msgs/msg/PointStamped"
    value_type = TargetPosition
    vector_field = "position"
    limit_field = "max_target_distance"
    what = "target position"
    fix = "send the object's position in the world frame [m]"


# Scalars and JSON ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GripperCodec(Codec[float]):
    """A gripper set-point, 0 closed .. 1 fully open, as ``std_msgs/msg/Float64``."""

    name: ClassVar[str] = "gripper"
    msgtype: ClassVar[str] = "std_msgs/msg/Float64"

    def encode(self, value: float) -> bytes:
        writer = CdrWriter()
        writer.f64(float(value))
        return writer.payload()

    def _decode(self, payload: bytes) -> float:
        reader = CdrReader(payload, self.msgtype)
        value = reader.f64("data")
        reader.finish()
        if not math.isfinite(value):
            raise MessageError(Problem.NAN, f"gripper set-point is {value}")
        if not 0.0 <= value <= 1.0:
            raise MessageError(Problem.RANGE, f"gripper set-point {value} outside 0 (closed) .. 1 (open)")
        return value


@dataclass(frozen=True)
class EstopCodec(Codec[bool]):
    """Emergency stop as ``std_msgs/msg/Bool``: true engages (the arm holds), false releases."""

    name: ClassVar[str] = "estop"
    msgtype: ClassVar[str] = "std_msgs/msg/Bool"

    def encode(self, value: bool) -> bytes:
        writer = CdrWriter()
        writer.u8(1 if value else 0)
        return writer.payload()

    def _decode(self, payload: bytes) -> bool:
        reader = CdrReader(payload, self.msgtype)
        value = reader.u8("data")
        reader.finish()
        if value > 1:
            raise MessageError(Problem.RANGE, f"Bool byte is {value}, expected 0 or 1")
        return bool(value)


def _refuse_constant(name: str) -> float:
    raise MessageError(Problem.NAN, f"JSON holds {name}; send finite numbers")


def _finite_float(text: str) -> float:
    """A JSON number as a float; one too large for a double (``1e999``) would otherwise be inf."""
    value = float(text)
    if not math.isfinite(value):
        raise MessageError(
            Problem.NAN, f"JSON number {text[:32]} is beyond a double's range; send finite numbers"
        )
    return value


@dataclass(frozen=True)
class JsonCodec(Codec[dict[str, Any]]):
    """A JSON object as ``std_msgs/msg/String`` (status, service requests and replies)."""

    name: ClassVar[str] = "json"
    msgtype: ClassVar[str] = "std_msgs/msg/String"

    def encode(self, value: Mapping[str, Any]) -> bytes:
        writer = CdrWriter()
        try:
            writer.string(json.dumps(value, allow_nan=False, separators=(",", ":"), default=_jsonable))
        except ValueError as error:
            raise MessageError(Problem.NAN, f"cannot send {value!r} as JSON: {error}") from None
        return writer.payload()

    def _decode(self, payload: bytes) -> dict[str, Any]:
        if len(payload) > self.limits.max_json_bytes:
            raise MessageError(
                Problem.RANGE, f"JSON of {len(payload)} bytes exceeds {self.limits.max_json_bytes}"
            )
        reader = CdrReader(payload, self.msgtype)
        text = reader.string("data")
        reader.finish()
        try:
            value = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
        except json.JSONDecodeError as error:
            raise MessageError(Problem.DECODE, f"String is not JSON: {error}") from None
        except RecursionError:
            raise MessageError(Problem.DECODE, "JSON is nested too deeply to decode") from None
        if not isinstance(value, dict):
            raise MessageError(Problem.TYPE, f"JSON is a {type(value).__name__}, expected an object")
        return value


def _jsonable(value: Any) -> Any:
    """Plain JSON values for numpy scalars and arrays."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


@dataclass(frozen=True)
class EventCodec(JsonCodec):
    """A bus event: a JSON object with an ``event`` name (``hold``, ``episode_end``, ...)."""

    name: ClassVar[str] = "event"

    def _decode(self, payload: bytes) -> dict[str, Any]:
        value = super()._decode(payload)
        if not isinstance(value.get("event"), str):
            raise MessageError(Problem.TYPE, 'event JSON lacks a string "event" field')
        return value


JOINT_STATE = JointStateCodec()
JOINT_COMMAND = JointCommandCodec()
IMAGE = ImageCodec()
CARTESIAN = CartesianCodec()
TARGET = TargetCodec()
GRIPPER = GripperCodec()
ESTOP = EstopCodec()
JSON = JsonCodec()
EVENT = EventCodec()

CODECS: dict[str, Codec[Any]] = {
    codec.name: codec
    for codec in (JOINT_STATE, JOINT_COMMAND, IMAGE, CARTESIAN, TARGET, GRIPPER, ESTOP, JSON, EVENT)
}
"""Codec name (``stack.bus.keys.Topic.codec``) -> codec with the default limits."""
