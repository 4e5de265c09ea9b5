"""``python -m stack.bus.tools.monitor``: a live table of the bus.

For every key of the namespace: samples seen, rate over the last seconds, size, time since the
last sample, sequence gaps (samples lost between sender and here) and samples a node would drop
as invalid; then the nodes that are alive (liveliness tokens), the arm node's status (hold and
episode) and the latest events. ``--json`` prints one final snapshot as a JSON object instead.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from stack import cli
from stack.bus.exceptions import ServiceError
from stack.bus.keys import Keys
from stack.bus.messages import EVENT, unpack_attachment
from stack.bus.node import call
from stack.bus.tools.common import check, codec_of, emit, stop_on_signals, tool_node, tool_parser

RATE_WINDOW = 2.0
"""Seconds over which the rate is measured."""


@dataclass
class KeyStats:
    """What the monitor knows about one key."""

    count: int = 0
    bytes: int = 0
    last_size: int = 0
    last_seen: float = 0.0
    gaps: int = 0
    invalid: int = 0
    last_error: str = ""
    last_seq: int | None = None
    arrivals: deque[float] = field(default_factory=deque)

    def rate(self, now: float) -> float:
        """Samples per second over the last RATE_WINDOW seconds."""
        while self.arrivals and self.arrivals[0] < now - RATE_WINDOW:
            self.arrivals.popleft()
        return len(self.arrivals) / RATE_WINDOW


class Monitor:
    """Collects the statistics (from Zenoh's threads) and renders them."""

    def __init__(self, keys: Keys, validate: bool = True) -> None:
        self.keys = keys
        self.validate = validate
        self.stats: dict[str, KeyStats] = {}
        self.alive: dict[str, float] = {}
        self.left: dict[str, float] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=5)
        self.status: dict[str, Any] | None = None
        self._lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        attachment = sample.attachment
        stamp = unpack_attachment(attachment.to_bytes() if attachment is not None else None)
        codec = codec_of(self.keys, key)
        # Events are few and the table shows the latest, so they are decoded even without validation.
        decode = self.validate or key == self.keys.events
        error = check(codec, payload) if (codec is not None and decode) else None
        now = time.monotonic()
        with self._lock:
            stats = self.stats.setdefault(key, KeyStats())
            stats.count += 1
            stats.bytes += len(payload)
            stats.last_size = len(payload)
            stats.last_seen = now
            stats.arrivals.append(now)
            if stamp is not None:
                seq = stamp[0]
                if stats.last_seq is not None and seq > stats.last_seq + 1:
                    stats.gaps += seq - stats.last_seq - 1
                stats.last_seq = seq
            if error is not None:
                stats.invalid += 1
                stats.last_error = str(error)
            elif key == self.keys.events:
                self.events.append(EVENT.decode(payload))

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        name = self.keys.node_name(str(sample.key_expr))
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive[name] = time.monotonic()
                self.left.pop(name, None)
            else:
                self.alive.pop(name, None)
                self.left[name] = time.monotonic()

    def snapshot(self) -> dict[str, Any]:
        """Everything as JSON-ready values."""
        now = time.monotonic()
        with self._lock:
            keys = {
                key: {
                    "count": s.count,
                    "rate_hz": round(s.rate(now), 2),
                    "bytes": s.last_size,
                    "age_s": round(now - s.last_seen, 3),
                    "gaps": s.gaps,
                    "invalid": s.invalid,
                    "last_error": s.last_error,
                }
                for key, s in sorted(self.stats.items())
            }
            return {
                "keys": keys,
                "nodes": sorted(self.alive),
                "left": sorted(self.left),
                "status": self.status,
                "events": list(self.events),
            }

    def render(self) -> str:
        """The table as text."""
        snap = self.snapshot()
        prefix = self.keys.namespace + "/"
        lines = [
            f"{'key':<28} {'count':>7} {'rate/s':>8} {'bytes':>7} {'age/s':>7} {'gaps':>5} {'invalid':>7}"
        ]
        for key, s in snap["keys"].items():
            name = key[len(prefix) :] if key.startswith(prefix) else key
            lines.append(
                f"{name:<28} {s['count']:>7} {s['rate_hz']:>8.1f} {s['bytes']:>7} {s['age_s']:>7.2f} "
                f"{s['gaps']:>5} {s['invalid']:>7}"
            )
            if s["last_error"]:
                lines.append(f"    last invalid: {s['last_error'][:100]}")
        lines.append(f"nodes alive: {', '.join(snap['nodes']) or '(none)'}")
        if snap["left"]:
            lines.append(f"nodes gone:  {', '.join(snap['left'])}")
        status = snap["status"]
        if status:
            hold = f"HOLDING ({status['hold_reason']})" if status.get("holding") else "moving"
            lines.append(
                f"arm: {hold}, clock {status.get('clock')}, episode {status.get('episode')}, "
                f"step {status.get('steps')}, estop {'ON' if status.get('estop') else 'off'}"
            )
        for event in snap["events"]:
            lines.append(f"event: {json.dumps(event)[:110]}")
        return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("monitor", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between table refreshes")
    parser.add_argument("--duration", type=cli.positive_seconds, help="stop after this many seconds")
    parser.add_argument("--json", action="store_true", help="print one JSON snapshot at the end, no table")
    parser.add_argument("--no-status", action="store_true", help="do not query the arm node's status")
    parser.add_argument(
        "--no-validate", action="store_true", help="do not decode samples other than events (saves CPU)"
    )
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    node = tool_node("monitor", args)
    monitor = Monitor(node.keys, validate=not args.no_validate)
    node.session.declare_subscriber(node.keys.everything, monitor.on_sample)
    node.session.liveliness().declare_subscriber(node.keys.nodes, monitor.on_liveliness, history=True)
    deadline = time.monotonic() + args.duration if args.duration is not None else float("inf")
    tty = sys.stdout.isatty() and not args.json
    try:
        while not stop.is_set():
            wait = min(args.interval, deadline - time.monotonic())
            if wait <= 0:
                break
            stop.wait(wait)
            if not args.no_status:
                try:
                    monitor.status = call(node.session, node.keys.srv_status, timeout=min(0.5, args.interval))
                except ServiceError:
                    monitor.status = None
            if args.json:
                continue
            if not emit(("\033[2J\033[H" if tty else "") + monitor.render() + ("" if tty else "\n")):
                break
    finally:
        if args.json:
            emit(json.dumps(monitor.snapshot()))
        node.close()
    return 0


if __name__ == "__main__":
    cli.run(main)
