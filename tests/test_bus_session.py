"""Sessions: peer mode, explicit endpoints, loopback and no multicast by default, clear errors."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import pytest
from bus_helpers import hub_and_peer, wait_until

from stack.bus.exceptions import BusConfigError
from stack.bus.launch import free_endpoint
from stack.bus.session import (
    LOOPBACK_ANY_PORT,
    BusConfig,
    add_bus_arguments,
    bus_arguments,
    bus_config_from_args,
    check_endpoint,
    open_session,
)


def setting(config: BusConfig, key: str) -> object:
    return json.loads(config.zenoh_config().get_json(key))


def test_default_is_a_peer_on_loopback_without_multicast() -> None:
    config = BusConfig()
    assert setting(config, "mode") == "peer"
    assert setting(config, "scouting/multicast/enabled") is False
    assert setting(config, "listen/endpoints") == [LOOPBACK_ANY_PORT]
    connect = BusConfig(connect=("tcp/10.0.0.2:7447",))
    assert setting(connect, "connect/endpoints") == ["tcp/10.0.0.2:7447"]


@pytest.mark.parametrize(
    "endpoint", ["127.0.0.1:7447", "tcp/127.0.0.1", "tcp/:7447", "tcp/host:99999", "tcp 1:2"]
)
def test_malformed_endpoints_are_refused_with_the_form(endpoint: str) -> None:
    with pytest.raises(BusConfigError, match="PROTOCOL/HOST:PORT"):
        check_endpoint(endpoint)
    with pytest.raises(BusConfigError):
        BusConfig(connect=(endpoint,))


def test_good_endpoints_pass() -> None:
    for endpoint in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "udp/192.168.1.4:7000", "tcp/robot.local:7447"):
        assert check_endpoint(endpoint) == endpoint


def test_a_config_file_is_the_base_and_options_override_it(tmp_path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ listen: { endpoints: ["tcp/127.0.0.1:17000"] }, scouting: { multicast: { enabled: true } } }'
    )
    from_file = BusConfig(config_file=path)
    assert setting(from_file, "listen/endpoints") == ["tcp/127.0.0.1:17000"]
    assert setting(from_file, "scouting/multicast/enabled") is True  # the file says so explicitly
    overridden = BusConfig(config_file=path, listen=("tcp/127.0.0.1:17001",))
    assert setting(overridden, "listen/endpoints") == ["tcp/127.0.0.1:17001"]
    with pytest.raises(BusConfigError, match="does not exist"):
        BusConfig(config_file=tmp_path / "missing.json5").zenoh_config()
    broken = tmp_path / "broken.json5"
    broken.write_text("{ listen: ")
    with pytest.raises(BusConfigError, match="not valid"):
        BusConfig(config_file=broken).zenoh_config()


def test_a_port_in_use_says_how_to_fix_it() -> None:
    endpoint = free_endpoint()
    with open_session(BusConfig(listen=(endpoint,))), pytest.raises(BusConfigError, match="--listen"):
        open_session(BusConfig(listen=(endpoint,)))


def test_two_peers_talk_and_a_third_without_endpoints_hears_nothing() -> None:
    hub, peer = hub_and_peer()
    got: list[bytes] = []
    stray: list[bytes] = []
    with open_session(hub) as a, open_session(peer) as b, open_session(BusConfig()) as c:
        b.declare_subscriber("test/key", lambda s: got.append(s.payload.to_bytes()))
        c.declare_subscriber("test/key", lambda s: stray.append(s.payload.to_bytes()))
        assert wait_until(lambda: (a.put("test/key", b"hello"), bool(got))[1], timeout=10)
        # Long enough for scouting to find c (multicast does, within 0.2 s here), were it on.
        for _ in range(20):
            a.put("test/key", b"hello")
            time.sleep(0.1)
    assert got[0] == b"hello" and len(got) > 20
    assert stray == []  # no multicast scouting: c never found the others


def test_cli_options_round_trip() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    argv = ["--listen", "tcp/127.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447", "--namespace", "lab/arm1"]
    config = bus_config_from_args(parser.parse_args(argv))
    assert config == BusConfig(
        listen=("tcp/127.0.0.1:7447",), connect=("tcp/10.0.0.2:7447",), namespace="lab/arm1"
    )
    assert bus_config_from_args(parser.parse_args(bus_arguments(config))) == config
    assert bus_config_from_args(parser.parse_args([])) == BusConfig()
    assert "--connect ENDPOINT" in parser.format_help()


def test_a_session_left_open_does_not_hang_the_exit() -> None:
    code = (
        "from stack.bus.session import BusConfig, open_session\n"
        "session = open_session(BusConfig())\n"
        "session.declare_subscriber('a/b', lambda sample: None)\n"
        "raise SystemExit(3)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 3
