"""Opening a Zenoh session: peer mode, explicit endpoints, loopback and no multicast by default.

By default a node listens on a free loopback port (``tcp/127.0.0.1:0``) and scouts nothing, so
nothing leaves the machine and two test runs never see each other. ``--connect`` and ``--listen``
(or a Zenoh JSON5 config file) span machines; peers that connect to one common node find each
other through Zenoh's gossip and link directly, so every node needs to know one endpoint only.
"""

from __future__ import annotations

import argparse
import atexit
import json
import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from stack.bus.exceptions import BusConfigError
from stack.bus.keys import DEFAULT_NAMESPACE, Keys

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
"""Default listen endpoint: loopback, a port the system picks."""

MODES = ("peer", "client", "router")

_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9\-]*)/(?P<address>[^\s#?]+)(?P<rest>[#?]\S*)?")
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` when it reads as a Zenoh locator (``tcp/127.0.0.1:7447``).

    Raises:
        BusConfigError: naming the endpoint and the expected form.
    """
    match = _ENDPOINT.fullmatch(endpoint)
    fix = "write it as PROTOCOL/HOST:PORT, for example tcp/127.0.0.1:7447 or tcp/[::1]:7447"
    if match is None:
        raise BusConfigError(f"endpoint {endpoint!r} is not a Zenoh locator; {fix}")
    if match["proto"] in _IP_PROTOCOLS:
        host, _, port = match["address"].rpartition(":")
        if not host or not port.isdigit() or int(port) > 65535:
            raise BusConfigError(f"endpoint {endpoint!r} needs a host and a port 0..65535; {fix}")
    return endpoint


@dataclass(frozen=True)
class BusConfig:
    """How a node joins the bus."""

    listen: tuple[str, ...] | None = None
    """Endpoints to listen on; None: the config file's, else ``tcp/127.0.0.1:0`` (a free loopback port)."""
    connect: tuple[str, ...] = ()
    """Endpoints of other nodes to connect to (retried in the background until they are up)."""
    config_file: Path | None = None
    """A Zenoh JSON5 configuration to start from; the options above override its endpoints."""
    namespace: str = DEFAULT_NAMESPACE
    """Key prefix of the robot, see ``stack.bus.keys``."""
    mode: str = "peer"
    """Zenoh mode: ``peer`` (default), or ``client`` to go through a router."""
    multicast: bool = False
    """Multicast scouting; off so that nodes find only the endpoints they are given."""
    extra: tuple[tuple[str, str], ...] = field(default=())
    """Further (key, JSON5 value) settings, for example ``("transport/unicast/lowlatency", "true")``."""

    def __post_init__(self) -> None:
        for endpoint in (*(self.listen or ()), *self.connect):
            check_endpoint(endpoint)
        if self.mode not in MODES:
            raise BusConfigError(f"mode {self.mode!r} unknown; choose one of {list(MODES)}")
        Keys(self.namespace)  # validates the namespace

    @property
    def keys(self) -> Keys:
        """The key expressions of this namespace."""
        return Keys(self.namespace)

    def zenoh_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` these options describe.

        Raises:
            BusConfigError: for a missing or malformed config file or a setting Zenoh refuses.
        """
        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise BusConfigError(f"Zenoh config file {path} does not exist; pass an existing JSON5 file")
            try:
                config = zenoh.Config.from_file(str(path))
            except zenoh.ZError as error:
                raise BusConfigError(f"Zenoh config file {path} is not valid: {error}") from None
        else:
            config = zenoh.Config()
        listen = self.listen
        if listen is None:
            listen = () if _configured(config, "listen/endpoints") else (LOOPBACK_ANY_PORT,)
        settings: list[tuple[str, str]] = [("mode", json.dumps(self.mode))]
        if listen:
            settings.append(("listen/endpoints", json.dumps(list(listen))))
        if self.connect:
            settings.append(("connect/endpoints", json.dumps(list(self.connect))))
        if not (self.config_file is not None and _configured(config, "scouting/multicast/enabled")):
            settings.append(("scouting/multicast/enabled", json.dumps(self.multicast)))
        settings.extend(self.extra)
        for key, value in settings:
            try:
                config.insert_json5(key, value)
            except zenoh.ZError as error:
                raise BusConfigError(f"Zenoh refuses {key} = {value}: {error}") from None
        return config


def _configured(config: zenoh.Config, key: str) -> bool:
    """Whether ``config`` sets ``key`` itself (not Zenoh's per-mode default)."""
    value = json.loads(config.get_json(key))
    return value is not None and not (isinstance(value, dict) and set(value) >= {"peer", "router"})


_OPEN_SESSIONS: list[zenoh.Session] = []


def _close_open_sessions() -> None:
    """Close every session still open, so that the interpreter can exit.

    zenoh-python runs subscriber callbacks on threads that end only when their session closes,
    and the interpreter joins such threads before ``atexit`` handlers run: a session left open
    (a node that raised before its ``close()``) would hang the exit. Hence the pre-join hook.
    """
    for session in _OPEN_SESSIONS:
        if not session.is_closed():
            session.close()
    _OPEN_SESSIONS.clear()


# CPython's pre-join exit hook (the one concurrent.futures uses), else plain atexit.
getattr(threading, "_register_atexit", atexit.register)(_close_open_sessions)


def open_session(config: BusConfig) -> zenoh.Session:
    """A Zenoh session for ``config``; close it (or use ``with``) when done.

    A session still open when the interpreter exits is closed then.

    Raises:
        BusConfigError: when Zenoh cannot open it, for example a listen port already in use.
    """
    zenoh_config = config.zenoh_config()
    try:
        session = zenoh.open(zenoh_config)
    except zenoh.ZError as error:
        hint = (
            "another process listens there; pick a free port with --listen tcp/127.0.0.1:PORT"
            if "in use" in str(error)
            else "check the --listen/--connect endpoints and the config file"
        )
        raise BusConfigError(f"cannot open the Zenoh session: {error}; {hint}") from None
    _OPEN_SESSIONS[:] = [s for s in _OPEN_SESSIONS if not s.is_closed()]
    _OPEN_SESSIONS.append(session)
    return session


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--listen``, ``--connect``, ``--bus-config`` and ``--namespace`` to a node's parser."""
    group = parser.add_argument_group("bus", "how the node joins the Zenoh bus (peer mode, no multicast)")
    group.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {LOOPBACK_ANY_PORT}: a free loopback port)",
    )
    group.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        default=[],
        help="endpoint of another node to connect to, repeatable, e.g. tcp/127.0.0.1:7447",
    )
    group.add_argument(
        "--bus-config",
        type=Path,
        metavar="FILE",
        help="Zenoh JSON5 config file (endpoints above override it)",
    )
    group.add_argument(
        "--namespace",
        default=DEFAULT_NAMESPACE,
        help=f"key prefix of the robot (default {DEFAULT_NAMESPACE})",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The BusConfig of parsed arguments from a parser set up by :func:`add_bus_arguments`."""
    return BusConfig(
        listen=tuple(args.listen) if args.listen else None,
        connect=tuple(args.connect),
        config_file=args.bus_config,
        namespace=args.namespace,
    )


def bus_arguments(config: BusConfig) -> list[str]:
    """Command-line arguments that reproduce ``config`` in a child node (inverse of the parser)."""
    argv: list[str] = []
    for endpoint in config.listen or ():
        argv += ["--listen", endpoint]
    for endpoint in config.connect:
        argv += ["--connect", endpoint]
    if config.config_file is not None:
        argv += ["--bus-config", str(config.config_file)]
    return [*argv, "--namespace", config.namespace]


def loopback_endpoints(ports: Sequence[int]) -> tuple[str, ...]:
    """``tcp/127.0.0.1:PORT`` for each port."""
    return tuple(f"tcp/127.0.0.1:{port}" for port in ports)
