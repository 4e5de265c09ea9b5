"""Plain CDR (XCDR1), the encoding of ROS 2 messages, for the few layouts the bus carries.

A writer that produces exactly the bytes of rosbags' ``Typestore.serialize_cdr`` (little endian,
primitives aligned to their size counted from the end of the 4-byte encapsulation header, strings
as a uint32 length that counts the trailing NUL, no padding after the last field), and a reader of
either byte order that checks every length against the payload before it trusts it. It is several
times faster than rosbags' generic code on these small messages (see ``bench/bus.py``), which
matters because the bus decodes every sample twice per control step; ``stack.bus.messages``
packs the bus's own fixed layouts in one ``struct`` call each and uses this reader for the rest.
"""

from __future__ import annotations

import functools
import math
import struct

import numpy as np
from numpy.typing import NDArray

from stack.bus.exceptions import MessageError, Problem

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
"""CDR encapsulation header: plain CDR, little endian, no options."""

_MAX_SEC = 2**31 - 1
_MAX_STAMP = float(_MAX_SEC)
_I32_U32 = {"<": struct.Struct("<iI"), ">": struct.Struct(">iI")}
_U32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}
_F64 = {"<": struct.Struct("<d"), ">": struct.Struct(">d")}
_F64X3 = {"<": struct.Struct("<3d"), ">": struct.Struct(">3d")}
_PACK_I32_U32 = _I32_U32["<"].pack
_PACK_U32 = _U32["<"].pack
_PACK_F64 = _F64["<"].pack
_PACK_F64X3 = _F64X3["<"].pack


def stamp_to_time(stamp: float) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (sec, nanosec) of a time [s], rounded to the nearest nanosecond.

    Raises:
        MessageError: for a NaN, infinite, negative or too large (>= 2**31 s) time.
    """
    if 0.0 <= stamp < _MAX_STAMP:  # every valid stamp but the last second, in one comparison
        return divmod(round(stamp * 1e9), 1_000_000_000)
    if not math.isfinite(stamp):
        raise MessageError(Problem.NAN, f"time stamp is {stamp}; stamp samples with a finite time [s]")
    nanoseconds = round(stamp * 1e9)
    sec, nanosec = divmod(nanoseconds, 1_000_000_000)
    if not 0 <= sec <= _MAX_SEC:
        raise MessageError(Problem.RANGE, f"time stamp {stamp} s is outside 0 .. 2**31 s")
    return sec, nanosec


def time_to_stamp(sec: int, nanosec: int) -> float:
    """The time [s] of a (sec, nanosec) pair, the float nearest to the exact value."""
    return (sec * 1_000_000_000 + nanosec) / 1e9


def canonical_stamp(stamp: float) -> float:
    """``stamp`` [s] as it reads after one trip over the bus (rounded to whole nanoseconds).

    Comparing canonical stamps is exact: a stamp survives any number of further trips unchanged.
    """
    return time_to_stamp(*stamp_to_time(stamp))


@functools.cache
def _f64_struct(order: str, count: int) -> struct.Struct:
    return struct.Struct(f"{order}{count}d")


class CdrWriter:
    """Builds one little-endian CDR payload, field by field, in declaration order."""

    __slots__ = ("buffer",)

    def __init__(self) -> None:
        self.buffer = bytearray(ENCAPSULATION_LE)

    def align(self, size: int) -> None:
        """Pad with zeros to a multiple of ``size`` bytes from the start of the data."""
        pad = -(len(self.buffer) - 4) % size
        if pad:
            self.buffer += bytes(pad)

    def u8(self, value: int) -> None:
        self.buffer.append(value)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buffer += _PACK_U32(value)

    def f64(self, value: float) -> None:
        self.align(8)
        self.buffer += _PACK_F64(value)

    def f64x3(self, values: NDArray[np.float64]) -> None:
        """Three float64 in a row, as ``geometry_msgs`` Vector3 and Point hold them."""
        self.align(8)
        self.buffer += _PACK_F64X3(float(values[0]), float(values[1]), float(values[2]))

    def string(self, text: str) -> None:
        raw = text.encode()
        self.align(4)
        self.buffer += _PACK_U32(len(raw) + 1)
        self.buffer += raw
        self.buffer.append(0)

    def header(self, stamp: float, frame_id: str) -> None:
        """``std_msgs/Header``: stamp [s] and frame."""
        self.align(4)
        self.buffer += _PACK_I32_U32(*stamp_to_time(stamp))
        self.string(frame_id)

    def string_sequence(self, texts: tuple[str, ...]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def payload(self) -> bytes:
        return bytes(self.buffer)


class CdrReader:
    """Reads one CDR payload field by field; every read checks the remaining length first.

    Raises ``MessageError`` (``Problem.DECODE``) on a bad header, a truncated field or a bad string,
    and (``Problem.TYPE``) from :meth:`finish` when more than alignment padding is left over,
    which is what a payload of another message type usually leaves.
    """

    __slots__ = ("data", "end", "order", "pos", "typename")

    def __init__(self, payload: bytes, typename: str) -> None:
        if len(payload) < 4 or payload[0] != 0 or payload[1] > 1:
            raise MessageError(
                Problem.DECODE,
                f"{len(payload)}-byte payload is not CDR (no valid encapsulation header); "
                f"publish {typename} serialized as CDR",
            )
        self.data = payload
        self.end = len(payload)
        self.order = "<" if payload[1] else ">"
        self.pos = 4
        self.typename = typename

    def _need(self, size: int, what: str) -> None:
        if self.pos + size > self.end:
            raise MessageError(
                Problem.DECODE,
                f"{self.typename} truncated: {what} needs {size} bytes at offset {self.pos}, "
                f"payload has {self.end}",
            )

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u8(self, what: str) -> int:
        self._need(1, what)
        value = self.data[self.pos]
        self.pos += 1
        return value

    def u32(self, what: str) -> int:
        self.align(4)
        self._need(4, what)
        (value,) = _U32[self.order].unpack_from(self.data, self.pos)
        self.pos += 4
        return int(value)

    def f64(self, what: str) -> float:
        self.align(8)
        self._need(8, what)
        (value,) = _F64[self.order].unpack_from(self.data, self.pos)
        self.pos += 8
        return float(value)

    def f64x3(self, what: str) -> NDArray[np.float64]:
        self.align(8)
        self._need(24, what)
        values = np.array(_F64X3[self.order].unpack_from(self.data, self.pos))
        self.pos += 24
        return values

    def string(self, what: str) -> str:
        size = self.u32(what)
        if size == 0:
            raise MessageError(Problem.DECODE, f"{self.typename}: {what} has length 0 (no NUL terminator)")
        self._need(size, what)
        start, self.pos = self.pos, self.pos + size
        if self.data[self.pos - 1] != 0:
            raise MessageError(Problem.DECODE, f"{self.typename}: {what} is not NUL-terminated")
        try:
            return self.data[start : self.pos - 1].decode()
        except UnicodeDecodeError as error:
            raise MessageError(Problem.DECODE, f"{self.typename}: {what} is not UTF-8 ({error})") from None

    def header(self) -> tuple[float, str]:
        """``std_msgs/Header`` as (stamp [s], frame_id)."""
        self.align(4)
        self._need(8, "header.stamp")
        sec, nanosec = _I32_U32[self.order].unpack_from(self.data, self.pos)
        self.pos += 8
        if sec < 0 or nanosec >= 1_000_000_000:
            raise MessageError(
                Problem.RANGE, f"{self.typename}: header.stamp ({sec} s, {nanosec} ns) invalid"
            )
        return time_to_stamp(sec, nanosec), self.string("header.frame_id")

    def string_sequence(self, what: str) -> tuple[str, ...]:
        count = self.u32(what)
        # Each string takes at least 5 bytes; a garbage count is refused before any work.
        self._need(5 * count, what)
        return tuple(self.string(f"{what}[{i}]") for i in range(count))

    def f64_tuple(self, what: str) -> tuple[float, ...]:
        """A float64 sequence as a tuple (faster than an array for a handful of values)."""
        count = self.u32(what)
        if not count:
            return ()
        self.align(8)
        self._need(8 * count, what)
        values: tuple[float, ...] = _f64_struct(self.order, count).unpack_from(self.data, self.pos)
        self.pos += 8 * count
        return values

    def u8_sequence(self, what: str) -> memoryview:
        count = self.u32(what)
        self._need(count, what)
        view = memoryview(self.data)[self.pos : self.pos + count]
        self.pos += count
        return view

    def finish(self) -> None:
        """Check that nothing but alignment padding (at most 3 bytes) follows the message."""
        left = self.end - self.pos
        if left > 3:
            raise MessageError(
                Problem.TYPE,
                f"{left} bytes left over after {self.typename}; the payload is another message type "
                "or corrupt",
            )
