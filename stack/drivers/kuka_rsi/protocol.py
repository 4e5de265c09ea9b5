"""The two RSI packets: the controller's ``<Rob>`` and the answer ``<Sen>`` (Ethernet RSI, XML over UDP).

Each interpolation cycle (4 ms with IPO_FAST, 12 ms with IPO) the controller sends::

    <Rob Type="KUKA">
      <RIst X="1346.0000" Y="0.0000" Z="-260.0000" A="0.0000" B="90.0000" C="0.0000"/>
      <RSol X="1346.0000" Y="0.0000" Z="-260.0000" A="0.0000" B="90.0000" C="0.0000"/>
      <AIPos A1="0.0000" A2="-90.0000" A3="90.0000" A4="0.0000" A5="45.0000" A6="0.0000"/>
      <ASPos A1="0.0000" A2="-90.0000" A3="90.0000" A4="0.0000" A5="45.0000" A6="0.0000"/>
      <Delay D="0"/>
      <IPOC>123456</IPOC>
    </Rob>

and expects, before its next cycle, an answer that echoes the ``IPOC``::

    <Sen Type="ImFree"><AK A1="0.0000" A2="0.0000" A3="0.0000" A4="0.0000" A5="0.0000" A6="0.0000"/>
    <IPOC>123456</IPOC></Sen>

Which elements the controller sends is set by its RSI ETHERNET configuration (``DEF_AIPos``,
``DEF_ASPos``, ``DEF_RIst``, ``DEF_RSol``, ``DEF_Delay``); this driver needs ``AIPos``, ``ASPos`` and
``IPOC``, and reads ``RIst``, ``RSol`` and ``Delay`` when present. Other elements (digital inputs,
external axes, currents) are skipped. Angles are in degrees, Cartesian positions in millimetres,
``A B C`` are KUKA's Z-Y'-X'' Euler angles in degrees.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.drivers.kuka_rsi.exceptions import RsiProtocolError

AXES: tuple[str, ...] = ("A1", "A2", "A3", "A4", "A5", "A6")
"""Attribute names of the six robot axes, in the order of ``JOINT_NAMES``."""
POSE: tuple[str, ...] = ("X", "Y", "Z", "A", "B", "C")
"""Attribute names of a Cartesian frame: position [mm] and Z-Y'-X'' Euler angles [deg]."""
DECIMALS = 4
"""Decimals written for each value, as the controller writes them; 1e-4 deg is far below encoder noise."""
MAX_PACKET = 8192
"""Largest datagram accepted [bytes]; a full ``<Rob>`` with every optional element is about 1.5 kB."""

_IPOC_WRAP = 2**32
_SEN_TYPE = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")
_NUMBER = re.compile(r"\s*[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\s*")
"""A decimal number as a KRC writes one: ASCII digits (``float`` takes ``1_0`` and other scripts' digits)."""
_INTEGER = re.compile(r"\s*-?[0-9]+\s*")
_NATURAL_LIMIT = 2**63
"""Integers the packets carry (IPOC, Delay D) are below this: they are kept in 64-bit fields."""


@dataclass(frozen=True)
class RobPacket:
    """One ``<Rob>`` packet from the controller."""

    ipoc: int
    """The controller's cycle stamp, echoed in the answer (milliseconds on KRC4/KRC5)."""
    aipos: NDArray[np.float64]
    """Actual axis positions A1..A6, shape (6,) [deg]."""
    aspos: NDArray[np.float64]
    """Set-point axis positions A1..A6, shape (6,) [deg]; with axis corrections active they include them."""
    delay: int = 0
    """The controller's count of late answers (``<Delay D>``); 0 when the element is not sent."""
    rist: NDArray[np.float64] | None = None
    """Actual Cartesian flange pose X Y Z [mm], A B C [deg], shape (6,); None when not sent."""
    rsol: NDArray[np.float64] | None = None
    """Set-point Cartesian pose X Y Z [mm], A B C [deg], shape (6,); None when not sent."""


@dataclass(frozen=True)
class SenPacket:
    """One ``<Sen>`` answer to the controller."""

    sen_type: str
    """The ``Type`` attribute, matching ``SENTYPE`` in the controller's RSI ETHERNET configuration."""
    ipoc: int
    """The IPOC of the ``<Rob>`` packet this answers."""
    corrections: NDArray[np.float64]
    """Axis corrections AK A1..A6, shape (6,) [deg], relative to the set-point when RSI started."""


def ipoc_delta(new: int, old: int) -> int:
    """``new - old`` for two IPOC stamps, across the wrap of the controller's 32-bit millisecond counter.

    Stamps below 2**32 are compared modulo 2**32 (the counter wraps after 49.7 days), so the
    result lies in [-2**31, 2**31); larger stamps are compared as they are.
    """
    if new >= _IPOC_WRAP or old >= _IPOC_WRAP:
        return new - old
    return (new - old + _IPOC_WRAP // 2) % _IPOC_WRAP - _IPOC_WRAP // 2


def check_sen_type(sen_type: str) -> str:
    """``sen_type`` if it can be written as the ``Type`` attribute, else a clear error."""
    if not _SEN_TYPE.fullmatch(sen_type):
        raise RsiProtocolError(
            f"<Sen> Type {sen_type!r} is not a plain XML name; use the SENTYPE of the controller's "
            "RSI ETHERNET configuration, for example 'ImFree'"
        )
    return sen_type


def _parse_document(data: bytes, root_tag: str) -> ET.Element:
    if len(data) > MAX_PACKET:
        raise RsiProtocolError(f"<{root_tag}> packet of {len(data)} bytes exceeds {MAX_PACKET} bytes")
    # A controller never sends declarations, entities or comments; refusing them keeps entity
    # expansion and other parser surprises out of a loop that must answer within milliseconds.
    if b"<!" in data:
        raise RsiProtocolError(f"<{root_tag}> packet contains a DOCTYPE, ENTITY, comment or CDATA section")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise RsiProtocolError(f"<{root_tag}> packet is not well-formed XML ({exc})") from None
    if root.tag != root_tag:
        raise RsiProtocolError(f"expected a <{root_tag}> packet, got <{root.tag}>")
    return root


def _value(element: ET.Element, name: str) -> float:
    text = element.get(name)
    if text is None:
        raise RsiProtocolError(f"<{element.tag}> lacks attribute {name}")
    try:
        value = float(text)
    except ValueError:
        raise RsiProtocolError(f"<{element.tag} {name}={text!r}> is not a number") from None
    if not math.isfinite(value):
        raise RsiProtocolError(f"<{element.tag} {name}={text!r}> is not finite")
    if not _NUMBER.fullmatch(text):
        raise RsiProtocolError(f"<{element.tag} {name}={text!r}> is not a number")
    return value


def _values(element: ET.Element, names: tuple[str, ...]) -> NDArray[np.float64]:
    attributes = element.attrib
    try:
        texts = [attributes[name] for name in names]
        if all(_NUMBER.fullmatch(text) for text in texts):
            values = [float(text) for text in texts]
            if all(math.isfinite(value) for value in values):
                return np.array(values)
    except (KeyError, ValueError):
        pass
    # The fast path failed: go attribute by attribute to name the defect.
    return np.array([_value(element, name) for name in names])


def _natural(text: str | None, what: str) -> int:
    if text is None or not _INTEGER.fullmatch(text):
        raise RsiProtocolError(f"{what} {text!r} is not an integer")
    value = int(text)
    if value < 0:
        raise RsiProtocolError(f"{what} {value} is negative")
    if value >= _NATURAL_LIMIT:
        raise RsiProtocolError(f"{what} {value} is out of range (at most {_NATURAL_LIMIT - 1})")
    return value


def _ipoc(root: ET.Element) -> int:
    elements = root.findall("IPOC")
    if not elements:
        raise RsiProtocolError(f"<{root.tag}> packet lacks <IPOC>")
    if len(elements) > 1:
        raise RsiProtocolError(f"<{root.tag}> packet has more than one <IPOC>")
    return _natural(elements[0].text, "<IPOC>")


def parse_rob(data: bytes) -> RobPacket:
    """Decode one ``<Rob>`` datagram.

    Raises:
        RsiProtocolError: for anything but a well-formed ``<Rob>`` with finite ``AIPos`` and
            ``ASPos`` (A1..A6) and an integer ``IPOC``, naming the first defect found.

    """
    root = _parse_document(data, "Rob")
    found: dict[str, NDArray[np.float64]] = {}
    delay: int | None = None
    for child in root:
        tag = child.tag
        if tag in ("AIPos", "ASPos", "RIst", "RSol"):
            if tag in found:
                raise RsiProtocolError(f"<Rob> packet has more than one <{tag}>")
            found[tag] = _values(child, AXES if tag[0] == "A" else POSE)
        elif tag == "Delay":
            if delay is not None:
                raise RsiProtocolError("<Rob> packet has more than one <Delay>")
            delay = _natural(child.get("D"), "<Delay D>")
    for tag in ("AIPos", "ASPos"):
        if tag not in found:
            raise RsiProtocolError(
                f"<Rob> packet lacks <{tag}>; enable DEF_{tag} in the controller's RSI ETHERNET configuration"
            )
    return RobPacket(
        ipoc=_ipoc(root),
        aipos=found["AIPos"],
        aspos=found["ASPos"],
        delay=0 if delay is None else delay,
        rist=found.get("RIst"),
        rsol=found.get("RSol"),
    )


def _attributes(names: tuple[str, ...], values: Sequence[float] | NDArray[np.float64]) -> str:
    if len(values) != len(names):
        raise RsiProtocolError(f"expected {len(names)} values for {names}, got {len(values)}")
    parts = []
    for name, value in zip(names, values, strict=True):
        if not math.isfinite(value):
            raise RsiProtocolError(f"value {name}={value} is not finite; refusing to send it")
        parts.append(f'{name}="{value:.{DECIMALS}f}"')
    return " ".join(parts)


def build_sen(
    ipoc: int, corrections: Sequence[float] | NDArray[np.float64], sen_type: str = "ImFree"
) -> bytes:
    """Encode the answer to the ``<Rob>`` packet stamped ``ipoc``.

    ``corrections``: AK A1..A6, shape (6,) [deg]. ``sen_type`` is not checked here (the
    configuration checks it once, see :func:`check_sen_type`).

    Raises:
        RsiProtocolError: for a non-finite correction or a wrong count.

    """
    return f'<Sen Type="{sen_type}"><AK {_attributes(AXES, corrections)}/><IPOC>{ipoc}</IPOC></Sen>'.encode()


def parse_sen(data: bytes) -> SenPacket:
    """Decode one ``<Sen>`` datagram (the controller's side of the exchange).

    Raises:
        RsiProtocolError: for anything but a well-formed ``<Sen>`` with finite ``AK`` and an ``IPOC``.

    """
    root = _parse_document(data, "Sen")
    element = root.find("AK")
    if element is None:
        raise RsiProtocolError("<Sen> packet lacks <AK>")
    return SenPacket(sen_type=root.get("Type", ""), ipoc=_ipoc(root), corrections=_values(element, AXES))


def build_rob(
    ipoc: int,
    aipos: Sequence[float] | NDArray[np.float64],
    aspos: Sequence[float] | NDArray[np.float64],
    delay: int = 0,
    rist: Sequence[float] | NDArray[np.float64] | None = None,
    rsol: Sequence[float] | NDArray[np.float64] | None = None,
) -> bytes:
    """Encode a ``<Rob>`` packet as a KRC4 controller lays it out (angles [deg], positions [mm])."""
    parts = ['<Rob Type="KUKA">']
    if rist is not None:
        parts.append(f"<RIst {_attributes(POSE, rist)}/>")
    if rsol is not None:
        parts.append(f"<RSol {_attributes(POSE, rsol)}/>")
    parts.append(f"<AIPos {_attributes(AXES, aipos)}/>")
    parts.append(f"<ASPos {_attributes(AXES, aspos)}/>")
    parts.append(f'<Delay D="{int(delay)}"/>')
    parts.append(f"<IPOC>{int(ipoc)}</IPOC></Rob>")
    return "".join(parts).encode()
