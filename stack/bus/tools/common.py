"""What the tools share: a parser with the bus options, a tool node, and generic decoding."""

from __future__ import annotations

import argparse
import functools
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np

from stack import cli
from stack.bus.exceptions import MessageError
from stack.bus.keys import TOPICS, Keys
from stack.bus.messages import CODECS, Codec
from stack.bus.node import Node, configure_logging
from stack.bus.session import add_bus_arguments, bus_config_from_args


def tool_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An argument parser with the bus options and ``--log-level``."""
    parser = argparse.ArgumentParser(prog=f"python -m stack.bus.tools.{prog}", description=description)
    parser.add_argument("--log-level", default="WARNING", help="logging level (default WARNING)")
    add_bus_arguments(parser)
    return parser


def tool_node(prog: str, args: argparse.Namespace) -> Node:
    """A node named ``<prog>-<pid>`` for a tool (tools show among the live nodes too)."""
    configure_logging(args.log_level)
    return Node(f"{prog}-{os.getpid()}", bus_config_from_args(args))


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so that a tool finishes its output cleanly."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


SILENCE_HINT_S = 3.0
"""After this long with nothing received, a tool says where it listens: else it would print nothing."""


class SilenceHint:
    """One line on stderr if nothing arrives in the first ``after`` seconds: endpoint or key may be wrong."""

    def __init__(self, prog: str, what: str, args: argparse.Namespace, after: float = SILENCE_HINT_S) -> None:
        where = ", ".join(args.connect) or "no --connect"
        self.text = (
            f"{prog}: nothing on {what} after {after:g} s (connected to {where}); check --connect and the "
            "key (python -m stack.bus.tools.monitor lists the live nodes and the keys with traffic)"
        )
        self.deadline = time.monotonic() + after
        self.said = False

    def check(self, received: int) -> None:
        """Call in the tool's loop with the count received so far."""
        if not self.said and received == 0 and time.monotonic() > self.deadline:
            print(self.text, file=sys.stderr, flush=True)
            self.said = True


def emit(line: str) -> bool:
    """Print ``line`` to stdout; False once its reader has gone (``| head``), so the tool can stop quietly."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        cli.silence_stdout()
        return False
    return True


def codec_of(keys: Keys, key: str) -> Codec[Any] | None:
    """The codec of a published key, or None for a key outside the namespace's topics."""
    topic = keys.topic(key)
    return CODECS[topic.codec] if topic is not None else None


def check(codec: Codec[Any], payload: bytes) -> MessageError | None:
    """The reason ``payload`` would be dropped by a node, or None when it is valid."""
    try:
        codec.decode(payload)
    except MessageError as error:
        return error
    return None


@functools.cache
def typestore() -> Any:
    """The ROS 2 Humble type store of rosbags (an independent CDR implementation), loaded on first use."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def ros_message(msgtype: str, payload: bytes) -> Any:
    """The payload decoded by rosbags into its ROS 2 message object."""
    return typestore().deserialize_cdr(payload, msgtype)


def message_definition(msgtype: str) -> str:
    """The ``ros2msg`` definition text of ``msgtype`` with its dependencies, as MCAP stores it."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def to_plain(value: Any, full: bool = False, max_items: int = 32) -> Any:
    """A ROS message (rosbags dataclass) as JSON-ready values; long arrays summarized unless ``full``."""
    if is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: to_plain(getattr(value, f.name), full, max_items)
            for f in fields(value)
            if f.name != "__msgtype__"
        }
    if isinstance(value, np.ndarray):
        if full or value.size <= max_items:
            return value.tolist()
        summary: dict[str, Any] = {"shape": list(value.shape), "dtype": str(value.dtype)}
        if value.size:
            summary |= {"min": value.min().item(), "max": value.max().item()}
        return summary
    if isinstance(value, list | tuple):
        return [to_plain(item, full, max_items) for item in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def known_topics(keys: Keys, only: Sequence[str] | None = None) -> list[str]:
    """Full keys of the namespace's topics, or of the suffixes in ``only``."""
    suffixes = list(TOPICS) if not only else [keys.suffix(keys.resolve(name)) or name for name in only]
    return [keys.key(suffix) for suffix in suffixes]
