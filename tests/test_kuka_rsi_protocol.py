"""RSI packets: the controller's <Rob> layout, the <Sen> answer, and clear errors for bad packets."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.drivers import DriverError
from stack.drivers.kuka_rsi import RsiConfig, RsiError, RsiProtocolError, parse_address
from stack.drivers.kuka_rsi.emulator import CORRUPTIONS, EmulatorConfig, corrupt_packet
from stack.drivers.kuka_rsi.protocol import (
    build_rob,
    build_sen,
    check_sen_type,
    ipoc_delta,
    parse_rob,
    parse_sen,
)

# A KRC4 packet as its RSI ETHERNET configuration sends it, with elements this driver skips.
KRC4_ROB = (
    b'<Rob Type="KUKA">'
    b'<RIst X="445.0000" Y="-0.0010" Z="830.0000" A="179.9990" B="0.0000" C="180.0000"/>'
    b'<RSol X="445.0000" Y="0.0000" Z="830.0000" A="180.0000" B="0.0000" C="180.0000"/>'
    b'<AIPos A1="0.0012" A2="-90.0000" A3="90.0010" A4="0.0000" A5="45.5000" A6="-0.2500"/>'
    b'<ASPos A1="0.0000" A2="-90.0000" A3="90.0000" A4="0.0000" A5="45.5000" A6="-0.2500"/>'
    b'<EIPos E1="0.0" E2="0.0" E3="0.0" E4="0.0" E5="0.0" E6="0.0"/>'
    b'<Digin i1="0" i2="0"/><Delay D="3"/><IPOC>4208471564</IPOC></Rob>'
)


def test_parses_the_controllers_layout() -> None:
    packet = parse_rob(KRC4_ROB)
    assert packet.ipoc == 4208471564
    assert packet.delay == 3
    np.testing.assert_array_equal(packet.aipos, [0.0012, -90.0, 90.001, 0.0, 45.5, -0.25])
    np.testing.assert_array_equal(packet.aspos, [0.0, -90.0, 90.0, 0.0, 45.5, -0.25])
    assert packet.rist is not None and packet.rsol is not None
    np.testing.assert_array_equal(packet.rist, [445.0, -0.001, 830.0, 179.999, 0.0, 180.0])
    np.testing.assert_array_equal(packet.rsol[:3], [445.0, 0.0, 830.0])


def test_optional_elements_may_be_absent() -> None:
    packet = parse_rob(
        b'<Rob Type="KUKA"><AIPos A1="1" A2="2" A3="3" A4="4" A5="5" A6="6"/>'
        b'<ASPos A1="1" A2="2" A3="3" A4="4" A5="5" A6="6"/><IPOC> 17 </IPOC></Rob>'
    )
    assert (packet.ipoc, packet.delay, packet.rist, packet.rsol) == (17, 0, None, None)


def test_sen_layout() -> None:
    sen = build_sen(4208471564, [0.1, -0.2, 0.0, 1.23456, -0.00004, 90.0], sen_type="ImFree")
    assert sen == (
        b'<Sen Type="ImFree"><AK A1="0.1000" A2="-0.2000" A3="0.0000" A4="1.2346" A5="-0.0000" '
        b'A6="90.0000"/><IPOC>4208471564</IPOC></Sen>'
    )
    answer = parse_sen(sen)
    assert (answer.sen_type, answer.ipoc) == ("ImFree", 4208471564)
    np.testing.assert_allclose(answer.corrections, [0.1, -0.2, 0.0, 1.2346, 0.0, 90.0])


def test_sen_refuses_non_finite_corrections() -> None:
    with pytest.raises(RsiProtocolError, match="not finite"):
        build_sen(1, [0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(RsiProtocolError, match="expected 6 values"):
        build_sen(1, [0.0] * 5)


angles = st.floats(min_value=-400.0, max_value=400.0, allow_nan=False)


@given(
    ipoc=st.integers(min_value=0, max_value=2**63 - 1),
    aipos=st.lists(angles, min_size=6, max_size=6),
    aspos=st.lists(angles, min_size=6, max_size=6),
    delay=st.integers(min_value=0, max_value=10**6),
)
@settings(max_examples=200, deadline=None)
def test_rob_round_trip(ipoc: int, aipos: list[float], aspos: list[float], delay: int) -> None:
    packet = parse_rob(build_rob(ipoc, aipos, aspos, delay=delay, rist=aipos))
    assert (packet.ipoc, packet.delay) == (ipoc, delay)
    np.testing.assert_allclose(packet.aipos, aipos, atol=5e-5)
    np.testing.assert_allclose(packet.aspos, aspos, atol=5e-5)
    assert packet.rist is not None
    np.testing.assert_allclose(packet.rist, aipos, atol=5e-5)


GOOD = build_rob(42, [0.0, -30.0, 100.0, 0.0, 20.0, 0.0], [0.0, -30.0, 100.0, 0.0, 20.0, 0.0], delay=1)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"", "not well-formed"),
        (b"hello", "not well-formed"),
        (GOOD[:-3], "not well-formed"),
        (GOOD.replace(b"<Rob", b"<Bob").replace(b"</Rob>", b"</Bob>"), "expected a <Rob> packet, got <Bob>"),
        (GOOD.replace(b"AIPos", b"AXPos"), "lacks <AIPos>; enable DEF_AIPos"),
        (GOOD.replace(b"ASPos", b"AXPos"), "lacks <ASPos>"),
        (GOOD.replace(b' A4="0.0000"', b"", 1), "<AIPos> lacks attribute A4"),
        (GOOD.replace(b'A2="-30.0000"', b'A2="-3O.0"', 1), "<AIPos A2='-3O.0'> is not a number"),
        (GOOD.replace(b'A3="100.0000"', b'A3="nan"', 1), "is not finite"),
        (GOOD.replace(b'A3="100.0000"', b'A3="inf"', 1), "is not finite"),
        (GOOD.replace(b"<IPOC>42</IPOC>", b""), "lacks <IPOC>"),
        (GOOD.replace(b"<IPOC>42", b"<IPOC>4x2"), "<IPOC> '4x2' is not an integer"),
        (GOOD.replace(b"<IPOC>42", b"<IPOC>-42"), "<IPOC> -42 is negative"),
        (GOOD.replace(b'D="1"', b'D="one"'), "<Delay D> 'one' is not an integer"),
        # Kept in 64-bit fields: a larger integer would end the answering process.
        (GOOD.replace(b"<IPOC>42", b"<IPOC>" + str(2**63).encode()), "out of range"),
        (GOOD.replace(b'D="1"', str(f'D="{2**64}"').encode()), "out of range"),
        (GOOD.replace(b"<IPOC>42</IPOC>", b"<IPOC>42</IPOC><IPOC>43</IPOC>"), "more than one <IPOC>"),
        (GOOD.replace(b"<Delay", b'<Delay D="0"/><Delay'), "more than one <Delay>"),
        # float() and int() take these; a controller never writes them.
        (GOOD.replace(b'A2="-30.0000"', b'A2="-3_0"', 1), "is not a number"),
        (GOOD.replace(b'A2="-30.0000"', 'A2="٥"'.encode(), 1), "is not a number"),
        (GOOD.replace(b"<IPOC>42", "<IPOC>١٢".encode()), "is not an integer"),
        (
            GOOD.replace(b"<Delay", b'<AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><Delay'),
            "more than one",
        ),
        (b'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]>' + GOOD, "DOCTYPE"),
        (GOOD.replace(b"</Rob>", b" " * 9000 + b"</Rob>"), "exceeds"),
    ],
)
def test_malformed_rob_raises_a_clear_error(data: bytes, message: str) -> None:
    with pytest.raises(RsiProtocolError, match=message.replace("(", r"\(").replace("[", r"\[")):
        parse_rob(data)


def test_the_root_error_is_the_drivers() -> None:
    with pytest.raises(DriverError):
        parse_rob(b"<Rob/>")


@pytest.mark.parametrize("mode", range(len(CORRUPTIONS)))
@pytest.mark.parametrize("position", [0.0, 0.37, 0.999])
def test_every_emulator_corruption_is_rejected(mode: int, position: float) -> None:
    noise = np.random.default_rng(mode).bytes(len(GOOD))
    with pytest.raises(RsiProtocolError):
        parse_rob(corrupt_packet(GOOD, mode, position, noise))


@given(data=st.binary(max_size=600))
@settings(max_examples=500, deadline=None)
def test_random_bytes_raise_only_protocol_errors(data: bytes) -> None:
    with pytest.raises(RsiProtocolError):
        parse_rob(data)


@given(cut=st.integers(min_value=0, max_value=len(GOOD) - 1), byte=st.integers(0, 255))
@settings(max_examples=500, deadline=None)
def test_mutated_packets_parse_or_raise_protocol_errors(cut: int, byte: int) -> None:
    mutated = GOOD[:cut] + bytes([byte]) + GOOD[cut + 1 :]
    try:
        packet = parse_rob(mutated)
    except RsiProtocolError:
        return
    assert np.all(np.isfinite(packet.aipos)) and np.all(np.isfinite(packet.aspos)) and packet.ipoc >= 0


def test_sen_type_must_be_an_xml_name() -> None:
    assert check_sen_type("ImFree") == "ImFree"
    with pytest.raises(RsiProtocolError, match="SENTYPE"):
        check_sen_type('Im"Free')
    with pytest.raises(RsiProtocolError):
        RsiConfig(sen_type="")


def test_config_checks() -> None:
    config = RsiConfig()
    assert config.sen_type == "ImFree" and config.ipoc_step == 4
    assert RsiConfig(cycle_time=0.012).ipoc_step == 12
    for bad in (
        {"cycle_time": 0.0},
        {"cycle_time": math.inf},
        {"max_step_deg": -1.0},
        {"max_step_deg": math.inf},
        {"connect_timeout": math.nan},
        {"miss_limit": 0},
        {"port": 70000},
        {"joint_lower": (0.0,) * 6, "joint_upper": (0.0,) * 6},
        {"joint_lower": (0.0,) * 5},
        {"realtime_priority": 100},
    ):
        with pytest.raises(RsiError):
            RsiConfig(**bad)


def test_parse_address() -> None:
    assert parse_address("192.168.1.25:59152") == ("192.168.1.25", 59152)
    assert parse_address("[::1]:7") == ("::1", 7)
    for bad in ("59152", "host:", ":1", "host:port", "host:70000", "host:\u00b2"):
        with pytest.raises(RsiError, match="HOST:PORT"):
            parse_address(bad)


def test_ipoc_delta() -> None:
    assert ipoc_delta(1004, 1000) == 4 and ipoc_delta(1000, 1004) == -4
    assert ipoc_delta(4, 2**32 - 4) == 8 and ipoc_delta(2**32 - 4, 4) == -8
    assert ipoc_delta(2**40 + 4, 2**40) == 4


@pytest.mark.parametrize(
    "bad",
    [{"drop": math.nan}, {"corrupt": 0.5, "drop": math.nan}, {"cycle_time": math.nan}, {"ipoc_start": -1}],
)
def test_emulator_settings_that_would_turn_its_faults_off_are_refused(bad: dict[str, float]) -> None:
    """NaN passes every comparison: a NaN rate would have switched off every fault, silently."""
    with pytest.raises(RsiError):
        EmulatorConfig(**bad)  # type: ignore[arg-type]
