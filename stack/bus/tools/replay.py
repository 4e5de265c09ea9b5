"""``python -m stack.bus.tools.replay IN.mcap``: publish a recording again, with its original timing.

Each message goes out on the key of its channel (``/stack/arm0/joint_states`` ->
``stack/arm0/joint_states``; ``--namespace`` moves it to another robot's namespace) when as much
time has passed since the first message as had passed in the recording (divided by ``--rate``).
Commands and the emergency stop are left out unless ``--with-commands``: replaying them would move
a live arm.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from stack import cli
from stack.bus.exceptions import BusConfigError
from stack.bus.keys import CMD_CARTESIAN, CMD_GRIPPER, CMD_JOINT, ESTOP, Keys
from stack.bus.messages import CODECS
from stack.bus.node import Node, TypedPublisher
from stack.bus.tools.common import stop_on_signals, tool_node, tool_parser

COMMAND_SUFFIXES = (CMD_CARTESIAN, CMD_JOINT, CMD_GRIPPER, ESTOP)


def recorded(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(key, log_time [ns], payload) of each message, in log-time order.

    Raises:
        BusConfigError: when the file is missing or not MCAP.
    """
    _check_file(path)
    with path.open("rb") as stream:
        try:
            reader = make_reader(stream)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                yield channel.topic.lstrip("/"), message.log_time, message.data
        except Exception as error:  # mcap raises several kinds for a corrupt file
            raise BusConfigError(f"{path} is not a readable MCAP file: {error}") from None


def _check_file(path: Path) -> None:
    if not path.is_file():
        raise BusConfigError(
            f"recording {path} does not exist; make one with python -m stack.bus.tools.record"
        )


def recorded_namespace(path: Path) -> str | None:
    """The namespace the recorder stored in the file's metadata, if any."""
    _check_file(path)
    with path.open("rb") as stream:
        try:
            for metadata in make_reader(stream).iter_metadata():
                if metadata.name == "stack.bus":
                    return metadata.metadata.get("namespace")
        except Exception:
            return None
    return None


def replay(
    node: Node,
    path: Path,
    rate: float = 1.0,
    with_commands: bool = False,
    stop: threading.Event | None = None,
    duration: float | None = None,
) -> dict[str, int]:
    """Publish the recording at ``path``; returns key -> messages published.

    Ends at the recording's end, when ``stop`` is set, or ``duration`` [s] after the start, even
    in the middle of a gap between two messages.
    """
    source = recorded_namespace(path)
    keys: Keys = node.keys
    publishers: dict[str, TypedPublisher[Any]] = {}
    published: dict[str, int] = {}
    stop = stop if stop is not None else threading.Event()
    start_wall = time.monotonic()
    deadline = start_wall + duration if duration is not None else math.inf
    first_log: int | None = None
    for key, log_time, payload in recorded(path):
        if stop.is_set() or time.monotonic() > deadline:
            break
        if source is not None and key.startswith(source + "/"):
            key = keys.key(key[len(source) + 1 :])
        topic = keys.topic(key)
        if topic is not None and topic.suffix in COMMAND_SUFFIXES and not with_commands:
            continue
        if first_log is None:
            first_log = log_time
        if rate > 0:
            due = start_wall + (log_time - first_log) / 1e9 / rate
            if stop.wait(max(0.0, min(due, deadline) - time.monotonic())) or due > deadline:
                break
        if key not in publishers:
            codec = CODECS[topic.codec] if topic is not None else CODECS["json"]
            publishers[key] = node.publisher(key, codec)
        publishers[key].put_payload(payload)
        published[key] = published.get(key, 0) + 1
    return published


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("replay", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("recording", type=Path, help="MCAP file written by record (or any ROS 2 MCAP)")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="speed factor (2: twice as fast; 0: no waiting)"
    )
    parser.add_argument("--with-commands", action="store_true", help="also replay cmd/* and estop")
    parser.add_argument("--duration", type=cli.positive_seconds, help="stop after this many seconds")
    parser.add_argument("--wait", type=float, default=0.5, help="seconds to let subscribers connect first")
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    node = tool_node("replay", args)
    try:
        stop.wait(args.wait)
        published = replay(node, args.recording, args.rate, args.with_commands, stop, args.duration)
    except BusConfigError as error:
        print(f"replay: {error}", file=sys.stderr)
        return 2
    finally:
        node.close()
    print(json.dumps({"published": published}), flush=True)
    return 0


if __name__ == "__main__":
    cli.run(main)
