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

The sequence number and the sender's wall-clock time travel in the Zenoh attachment
(:func:`pack_attachment`), not in the message, so the ROS 2 payload stays standard.
"""

from __future__ import annotations

import abc
import functools
import json
import math
import operator
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from stack.bus.cdr import (
    ENCAPSULATION_LE,
    CdrReader,
    CdrWriter,
    stamp_to_time,
    string_sequence_block,
    time_to_stamp,
)
from stack.bus.exceptions import MessageError, Problem
from stack.drivers.interface import JointCommand, JointState
from stack.robot.dh import JOINT_LIMITS, JOINT_NAMES
from stack.robot.urdf import FINGER_TRAVEL, JOINT_VELOCITY_LIMITS

T = TypeVar("T")

FINGER_JOINTS: tuple[str, str] = ("finger_left_joint", "finger_right_joint")
"""The URDF's prismatic finger joints; each opens by ``gripper x FINGER_TRAVEL`` [m]."""

WIRE_JOINT_NAMES: tuple[str, ...] = (*JOINT_NAMES, *FINGER_JOINTS)
"""Joint names of every JointState on the bus, in this order."""

_ARM = len(JOINT_NAMES)
_NAMES_BLOCK = string_sequence_block(WIRE_JOINT_NAMES)
_HALF_TRAVEL = FINGER_TRAVEL / 2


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
    def joint_bounds(self) -> tuple[float, ...]:
        """Accepted |q| per arm joint [rad], shape (6,)."""
        return tuple((JOINT_LIMITS + self.joint_margin).tolist())

    @functools.cached_property
    def finger_bound(self) -> float:
        """Accepted |finger - FINGER_TRAVEL / 2| [m]."""
        return FINGER_TRAVEL / 2 + self.finger_margin

    @functools.cached_property
    def speed_bounds(self) -> tuple[float, ...]:
        """Accepted |dq/dt| per joint of WIRE_JOINT_NAMES, shape (8,): arm [rad/s], fingers [m/s]."""
        arm = [v * self.joint_speed_factor for v in JOINT_VELOCITY_LIMITS]
        return (*arm, self.max_finger_speed, self.max_finger_speed)


DEFAULT_LIMITS = Limits()


def pack_attachment(seq: int, sent_ns: int) -> bytes:
    """The Zenoh attachment of a sample: sequence number and sender's wall clock [ns], 16 bytes."""
    return _ATTACHMENT.pack(seq, sent_ns)


def unpack_attachment(attachment: bytes | None) -> tuple[int, int] | None:
    """(seq, sent_ns) from an attachment, or None when absent or not ours."""
    if attachment is None or len(attachment) != _ATTACHMENT.size:
        return None
    seq, sent_ns = _ATTACHMENT.unpack(attachment)
    return int(seq), int(sent_ns)


_ATTACHMENT = struct.Struct("<QQ")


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
        return _image_encoding(self.data)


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
    but :class:`MessageError` comes out of a bad payload.
    """

    name: ClassVar[str]
    """Key in :data:`CODECS`, named by ``stack.bus.keys.TOPICS``."""
    msgtype: ClassVar[str]
    """ROS 2 message type, for example ``sensor_msgs/msg/JointState``."""
    limits: Limits = field(default=DEFAULT_LIMITS)
    """Ranges accepted on decode."""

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


def _vector(values: NDArray[np.float64], size: int, what: str) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (size,):
        raise MessageError(Problem.SHAPE, f"{what} has shape {array.shape}, expected ({size},)")
    return array


def _check_finite(values: NDArray[np.float64], what: str) -> None:
    if not np.all(np.isfinite(values)):
        raise MessageError(Problem.NAN, f"{what} holds NaN or infinity: {np.round(values, 4).tolist()}")


class _JointLayout:
    """The one fixed layout of the bus's own JointState payloads, packed and unpacked in one call.

    Every JointState this module writes has an empty frame id, the names of
    :data:`WIRE_JOINT_NAMES` and no efforts, so its bytes sit at fixed offsets: a single
    ``struct`` reads or writes all of them (about 1 µs instead of 5 field by field). Any other
    layout, such as a ROS 2 node's with a frame id or reordered names, takes the general reader.
    """

    def __init__(self, velocities: bool) -> None:
        n = len(WIRE_JOINT_NAMES)
        fields = [("iI", 4), ("I", 4), ("x", 1), (f"{len(_NAMES_BLOCK)}s", 4), ("I", 4), (f"{n}d", 8)]
        fields += [("I", 4), (f"{n}d", 8)] if velocities else [("I", 4)]
        fields.append(("I", 4))
        fmt, offset = "<4x", 0
        for code, align in fields:
            pad = -offset % align
            fmt += "x" * pad + code
            offset += pad + struct.calcsize("<" + code)
        self.struct = struct.Struct(fmt)
        self.velocities = velocities
        self.count = n

    def pack(self, sec: int, nanosec: int, positions: list[float], velocities: list[float]) -> bytes:
        n = self.count
        tail = (n, *velocities, 0) if self.velocities else (0, 0)
        packed = self.struct.pack(sec, nanosec, 1, _NAMES_BLOCK, n, *positions, *tail)
        return ENCAPSULATION_LE + packed[4:]

    def unpack(self, payload: bytes) -> tuple[float, tuple[float, ...], tuple[float, ...]] | None:
        """(stamp, positions, velocities) when ``payload`` has exactly this layout, else None."""
        if len(payload) != self.struct.size or payload[1] != 1:
            return None
        fields = self.struct.unpack(payload)
        n = self.count
        if fields[2] != 1 or fields[3] != _NAMES_BLOCK or fields[4] != n or fields[-1] != 0:
            return None
        if self.velocities and fields[5 + n] != n:
            return None
        if not self.velocities and fields[5 + n] != 0:
            return None
        sec, nanosec = fields[0], fields[1]
        if sec < 0 or nanosec >= 1_000_000_000:
            return None
        velocities = fields[6 + n : 6 + 2 * n] if self.velocities else ()
        return time_to_stamp(sec, nanosec), fields[5 : 5 + n], velocities


def _read_joints(
    payload: bytes, limits: Limits, layout: _JointLayout, *, velocities_required: bool
) -> tuple[float, NDArray[np.float64], NDArray[np.float64], float]:
    """(stamp, arm positions (6,), arm velocities (6,), gripper 0..1) of a JointState payload."""
    fixed = layout.unpack(payload)
    if fixed is not None:  # the bus's own layout: shapes and names are right by construction
        return _checked_joints(*fixed, limits)
    reader = CdrReader(payload, JointStateCodec.msgtype)
    stamp, _ = reader.header()
    names = WIRE_JOINT_NAMES if reader.skip_block(_NAMES_BLOCK) else reader.string_sequence("name")
    position = reader.f64_tuple("position")
    velocity = reader.f64_tuple("velocity")
    effort = reader.f64_tuple("effort")
    reader.finish()
    count = len(names)
    if len(position) != count:
        raise MessageError(Problem.SHAPE, f"{len(position)} positions for {count} joint names")
    if len(velocity) not in ((count,) if velocities_required else (0, count)):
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
    return _checked_joints(stamp, position, velocity, limits)


def _checked_joints(
    stamp: float, position: tuple[float, ...], velocity: tuple[float, ...], limits: Limits
) -> tuple[float, NDArray[np.float64], NDArray[np.float64], float]:
    """The values, checked: |q| and |dq/dt| within the limits, fingers within their travel.

    One comparison per value on the way through (NaN fails every comparison); only a failure
    looks closer, to name NaN apart from out of range. Plain tuples: for eight values that is
    several times faster than numpy.
    """
    left, right = position[_ARM], position[_ARM + 1]
    if not (
        all(map(operator.le, map(abs, position), limits.joint_bounds))
        and abs(left - _HALF_TRAVEL) <= limits.finger_bound
        and abs(right - _HALF_TRAVEL) <= limits.finger_bound
    ):
        if not all(map(math.isfinite, position)):
            raise MessageError(Problem.NAN, f"joint positions hold NaN or infinity: {list(position)}")
        if not all(map(operator.le, map(abs, position), limits.joint_bounds)):
            raise MessageError(
                Problem.RANGE,
                f"joint positions {[round(q, 4) for q in position[:_ARM]]} rad exceed the ranges "
                f"±{[round(b, 3) for b in limits.joint_bounds]}",
            )
        raise MessageError(Problem.RANGE, f"finger positions {left}, {right} m outside 0 .. {FINGER_TRAVEL}")
    if velocity:
        if not all(map(operator.le, map(abs, velocity), limits.speed_bounds)):
            if not all(map(math.isfinite, velocity)):
                raise MessageError(Problem.NAN, f"joint velocities hold NaN or infinity: {list(velocity)}")
            raise MessageError(
                Problem.RANGE, f"joint velocities {[round(v, 3) for v in velocity[:_ARM]]} rad/s implausible"
            )
        arm_velocity = np.array(velocity[:_ARM])
    else:
        arm_velocity = np.zeros(_ARM)
    gripper = min(max((left + right) / 2.0 / FINGER_TRAVEL, 0.0), 1.0)
    return stamp, np.array(position[:_ARM]), arm_velocity, gripper


def _write_joints(
    layout: _JointLayout, stamp: float, positions: NDArray[np.float64], gripper: float, velocities: Any
) -> bytes:
    finger = float(gripper) * FINGER_TRAVEL
    arm = [*_vector(positions, _ARM, "joint positions").tolist(), finger, finger]
    speeds = [*_vector(velocities, _ARM, "joint velocities").tolist(), 0.0, 0.0] if layout.velocities else []
    return layout.pack(*stamp_to_time(stamp), arm, speeds)


_STATE_LAYOUT = _JointLayout(velocities=True)
_COMMAND_LAYOUT = _JointLayout(velocities=False)


@dataclass(frozen=True)
class JointStateCodec(Codec[JointState]):
    """The arm's measured state as ``sensor_msgs/msg/JointState`` (finger velocities read 0)."""

    name: ClassVar[str] = "joint_state"
    msgtype: ClassVar[str] = "sensor_msgs/msg/JointState"

    def encode(self, value: JointState) -> bytes:
        return _write_joints(_STATE_LAYOUT, value.stamp, value.positions, value.gripper, value.velocities)

    def _decode(self, payload: bytes) -> JointState:
        stamp, positions, velocities, gripper = _read_joints(
            payload, self.limits, _STATE_LAYOUT, velocities_required=True
        )
        return JointState(positions=positions, velocities=velocities, gripper=gripper, stamp=stamp)


@dataclass(frozen=True)
class JointCommandCodec(Codec[StampedJointCommand]):
    """A position set-point as ``sensor_msgs/msg/JointState`` (positions only)."""

    name: ClassVar[str] = "joint_command"
    msgtype: ClassVar[str] = "sensor_msgs/msg/JointState"

    def encode(self, value: StampedJointCommand) -> bytes:
        return _write_joints(_COMMAND_LAYOUT, value.stamp, value.positions, value.gripper, None)

    def _decode(self, payload: bytes) -> StampedJointCommand:
        stamp, positions, _, gripper = _read_joints(
            payload, self.limits, _COMMAND_LAYOUT, velocities_required=False
        )
        return StampedJointCommand(positions=positions, gripper=gripper, stamp=stamp)


_IMAGE_FORMATS: dict[str, tuple[np.dtype[Any], int]] = {
    "rgb8": (np.dtype(np.uint8), 3),
    "mono8": (np.dtype(np.uint8), 1),
    "32FC1": (np.dtype(np.float32), 1),
}
"""ROS encoding -> (element type, channels)."""


def _image_encoding(data: NDArray[Any]) -> str:
    if data.dtype == np.uint8 and data.ndim == 3 and data.shape[2] == 3:
        return "rgb8"
    if data.dtype == np.uint8 and data.ndim == 2:
        return "mono8"
    if data.dtype == np.float32 and data.ndim == 2:
        return "32FC1"
    raise MessageError(
        Problem.TYPE,
        f"image of dtype {data.dtype} and shape {data.shape} has no ROS encoding here; send (H, W, 3) "
        "uint8 (rgb8), (H, W) uint8 (mono8) or (H, W) float32 depth [m] (32FC1)",
    )


_IMAGE_START = struct.Struct("<xBxxiI")
_IMAGE_FRAME = struct.Struct("<4xiII")
_U32X2 = struct.Struct("<II")
_U32X3 = struct.Struct("<III")


@functools.lru_cache(maxsize=64)
def _image_head(frame_id: str, height: int, width: int, encoding: str, step: int) -> bytes:
    """An Image payload's bytes after the stamp and before the pixels (the same for every frame)."""
    writer = CdrWriter()
    writer.header(0.0, frame_id)
    writer.u32(height)
    writer.u32(width)
    writer.string(encoding)
    writer.u8(0)  # is_bigendian
    writer.u32(step)
    writer.u32(step * height)
    return bytes(writer.buffer[_IMAGE_START.size :])


_ImageFields = tuple[float, str, int, int, str, int, int, "memoryview | bytes"]


def _read_image(reader: CdrReader) -> _ImageFields:
    stamp, frame_id = reader.header()
    height = reader.u32("height")
    width = reader.u32("width")
    encoding = reader.string("encoding")
    big_endian = reader.u8("is_bigendian")
    step = reader.u32("step")
    data = reader.u8_sequence("data")
    reader.finish()
    return stamp, frame_id, height, width, encoding, big_endian, step, data


def _read_image_le(payload: bytes) -> _ImageFields | None:
    """The fields of a little-endian Image payload read at once, or None to leave it to the reader.

    Any irregularity (truncation, a bad string, left-over bytes) returns None, and the field-by-
    field reader then names the problem.
    """
    try:
        sec, nanosec, size = _IMAGE_FRAME.unpack_from(payload)
        pos = 16 + size
        if size == 0 or payload[pos - 1] != 0 or sec < 0 or nanosec >= 1_000_000_000:
            return None
        frame_id = payload[16 : pos - 1].decode()
        pos += -pos % 4
        height, width, size = _U32X3.unpack_from(payload, pos)
        pos += 12
        encoding = payload[pos : pos + size - 1].decode()
        pos += size
        if size == 0 or payload[pos - 1] != 0:
            return None
        big_endian = payload[pos]
        pos += 1
        pos += -pos % 4
        step, count = _U32X2.unpack_from(payload, pos)
        pos += 8
    except (struct.error, IndexError, UnicodeDecodeError):
        return None
    if not 0 <= len(payload) - pos - count <= 3:
        return None
    data = memoryview(payload)[pos : pos + count]
    return time_to_stamp(sec, nanosec), frame_id, height, width, encoding, big_endian, step, data


@dataclass(frozen=True)
class ImageCodec(Codec[CameraImage]):
    """Camera frames as ``sensor_msgs/msg/Image``; decoded pixels are a read-only view of the payload."""

    name: ClassVar[str] = "image"
    msgtype: ClassVar[str] = "sensor_msgs/msg/Image"

    def encode(self, value: CameraImage) -> bytes:
        data = value.data
        encoding = _image_encoding(data)
        height, width = data.shape[:2]
        step = width * data.itemsize * (3 if encoding == "rgb8" else 1)
        head = _image_head(value.frame_id, height, width, encoding, step)
        sec, nanosec = stamp_to_time(value.stamp)
        # One copy of the pixels: join writes them straight into the payload.
        start = _IMAGE_START.pack(1, sec, nanosec)
        return b"".join((start, head, np.ascontiguousarray(data).data.cast("B")))

    def _decode(self, payload: bytes) -> CameraImage:
        fields = _read_image_le(payload) if payload[1:2] == b"\x01" else None
        if fields is None:
            fields = _read_image(CdrReader(payload, self.msgtype))
        stamp, frame_id, height, width, encoding, big_endian, step, data = fields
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
        if step < row or len(data) != step * height:
            raise MessageError(
                Problem.SHAPE,
                f"{encoding} image {width}x{height} with step {step} needs {step * height} bytes "
                f"(step >= {row}), got {len(data)}",
            )
        if big_endian > 1:
            raise MessageError(Problem.DECODE, f"is_bigendian is {big_endian}, expected 0 or 1")
        element = dtype.newbyteorder(">" if big_endian else "<")
        rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)[:, :row]
        if step != row or element != dtype:
            pixels = np.ascontiguousarray(rows).view(element).astype(dtype)
        else:
            pixels = rows.view(dtype)
        pixels = pixels.reshape((height, width, 3) if channels == 3 else (height, width))
        if encoding == "32FC1":
            # min and max propagate NaN and show infinities: two passes check everything.
            low, high = float(pixels.min()), float(pixels.max())
            if not (math.isfinite(low) and math.isfinite(high)):
                raise MessageError(Problem.NAN, "depth image holds NaN or infinity; send metric depth [m]")
            if low < 0.0 or high > self.limits.max_depth:
                raise MessageError(
                    Problem.RANGE, f"depth {low:.3f} .. {high:.3f} m outside 0 .. {self.limits.max_depth} m"
                )
        return CameraImage(data=pixels, stamp=stamp, frame_id=frame_id)


@dataclass(frozen=True)
class CartesianCodec(Codec[CartesianCommand]):
    """The policy's TCP step as ``geometry_msgs/msg/Vector3Stamped`` [m]."""

    name: ClassVar[str] = "cartesian"
    msgtype: ClassVar[str] = "geometry_msgs/msg/Vector3Stamped"

    def encode(self, value: CartesianCommand) -> bytes:
        writer = CdrWriter()
        writer.header(value.stamp, value.frame_id)
        writer.f64x3(_vector(value.delta, 3, "Cartesian command"))
        return writer.payload()

    def _decode(self, payload: bytes) -> CartesianCommand:
        reader = CdrReader(payload, self.msgtype)
        stamp, frame_id = reader.header()
        delta = reader.f64x3("vector")
        reader.finish()
        _check_finite(delta, "Cartesian command")
        norm = math.hypot(*delta.tolist())
        if norm > self.limits.max_cartesian_step:
            raise MessageError(
                Problem.RANGE,
                f"Cartesian step of {norm:.3f} m exceeds {self.limits.max_cartesian_step} m; "
                "send the step for one control period [m]",
            )
        return CartesianCommand(delta=delta, stamp=stamp, frame_id=frame_id)


@dataclass(frozen=True)
class TargetCodec(Codec[TargetPosition]):
    """The object's position as ``geometry_msgs/msg/PointStamped`` [m]."""

    name: ClassVar[str] = "target"
    msgtype: ClassVar[str] = "geometry_msgs/msg/PointStamped"

    def encode(self, value: TargetPosition) -> bytes:
        writer = CdrWriter()
        writer.header(value.stamp, value.frame_id)
        writer.f64x3(_vector(value.position, 3, "target position"))
        return writer.payload()

    def _decode(self, payload: bytes) -> TargetPosition:
        reader = CdrReader(payload, self.msgtype)
        stamp, frame_id = reader.header()
        position = reader.f64x3("point")
        reader.finish()
        _check_finite(position, "target position")
        if math.hypot(*position.tolist()) > self.limits.max_target_distance:
            raise MessageError(Problem.RANGE, f"target {position.tolist()} m is implausibly far")
        return TargetPosition(position=position, stamp=stamp, frame_id=frame_id)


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
            value = json.loads(text, parse_constant=_refuse_constant)
        except json.JSONDecodeError as error:
            raise MessageError(Problem.DECODE, f"String is not JSON: {error}") from None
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
