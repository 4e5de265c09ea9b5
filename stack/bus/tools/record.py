"""``python -m stack.bus.tools.record OUT.mcap``: record the bus into an MCAP file.

The file uses the ROS 2 profile: each key becomes a channel named ``/<key>`` with message encoding
``cdr`` and a ``ros2msg`` schema (the full message definition), so Foxglove shows the camera
images and joint states, and ``ros2 bag``, ``mcap`` and rosbags read it. A message keeps the
sender's sequence number and send time (``publish_time``); ``log_time`` is the time of receipt.
Samples that a node would drop as invalid are not written (the summary counts them).
"""

from __future__ import annotations

import json
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh
from mcap.writer import CompressionType, Writer

from stack import cli
from stack.bus.keys import Keys
from stack.bus.messages import unpack_attachment
from stack.bus.tools.common import (
    SilenceHint,
    check,
    codec_of,
    known_topics,
    message_definition,
    stop_on_signals,
    tool_node,
    tool_parser,
)

PROFILE = "ros2"


class Recorder:
    """Writes samples to an MCAP file; call :meth:`write` from one thread only."""

    def __init__(self, path: Path, keys: Keys, compression: CompressionType = CompressionType.ZSTD) -> None:
        self.path = path
        self.keys = keys
        self._file = path.open("wb")
        self._writer = Writer(self._file, compression=compression)
        self._writer.start(profile=PROFILE, library="stack.bus.tools.record")
        self._writer.add_metadata("stack.bus", {"namespace": keys.namespace})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.written: dict[str, int] = {}
        """Key -> messages written."""
        self.invalid: dict[str, int] = {}
        """Key -> samples left out because they are invalid."""
        self.unknown: dict[str, int] = {}
        """Key -> samples left out because the key has no message type."""

    def _channel(self, key: str, msgtype: str) -> int:
        if key not in self._channels:
            if msgtype not in self._schemas:
                self._schemas[msgtype] = self._writer.register_schema(
                    name=msgtype, encoding="ros2msg", data=message_definition(msgtype).encode()
                )
            self._channels[key] = self._writer.register_channel(
                topic=f"/{key}", message_encoding="cdr", schema_id=self._schemas[msgtype]
            )
        return self._channels[key]

    def write(self, key: str, payload: bytes, attachment: bytes | None, received_ns: int) -> bool:
        """Write one sample; False when it was left out (unknown key or invalid)."""
        codec = codec_of(self.keys, key)
        if codec is None:
            self.unknown[key] = self.unknown.get(key, 0) + 1
            return False
        if check(codec, payload) is not None:
            self.invalid[key] = self.invalid.get(key, 0) + 1
            return False
        stamp = unpack_attachment(attachment)
        seq, sent_ns = stamp if stamp is not None else (self.written.get(key, 0), received_ns)
        self._writer.add_message(
            channel_id=self._channel(key, codec.msgtype),
            log_time=received_ns,
            data=payload,
            publish_time=sent_ns,
            sequence=seq % 2**32,
        )
        self.written[key] = self.written.get(key, 0) + 1
        return True

    def close(self) -> None:
        self._writer.finish()
        self._file.close()

    def summary(self) -> dict[str, Any]:
        return {
            "file": str(self.path),
            "written": self.written,
            "invalid": self.invalid,
            "unknown": self.unknown,
        }


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("record", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("out", type=Path, help="MCAP file to write")
    # One value per option, so that the option cannot swallow OUT (``--keys joint_states run.mcap``).
    parser.add_argument(
        "--keys",
        type=lambda text: [key for key in text.split(",") if key],
        action="extend",
        metavar="KEY[,KEY...]",
        help="only these key suffixes, comma-separated or the option repeated (default: every topic)",
    )
    parser.add_argument("--duration", type=cli.positive_seconds, help="stop after this many seconds")
    parser.add_argument("--count", type=int, help="stop after this many messages written")
    parser.add_argument("--no-compression", action="store_true", help="write uncompressed chunks")
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    node = tool_node("record", args)
    samples: queue.Queue[tuple[str, bytes, bytes | None, int]] = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        attachment = sample.attachment
        samples.put(
            (
                str(sample.key_expr),
                sample.payload.to_bytes(),
                attachment.to_bytes() if attachment else None,
                time.time_ns(),
            )
        )

    for key in known_topics(node.keys, args.keys):
        node.session.declare_subscriber(key, on_sample)
    recorder = Recorder(
        args.out, node.keys, CompressionType.NONE if args.no_compression else CompressionType.ZSTD
    )
    deadline = time.monotonic() + args.duration if args.duration is not None else float("inf")
    total = 0
    silence = SilenceHint("record", f"the {node.keys.namespace} topics", args)
    try:
        while not stop.is_set() and (args.count is None or total < args.count):
            silence.check(total)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                item = samples.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                continue
            total += recorder.write(*item)
    finally:
        node.close()
        recorder.close()
        print(json.dumps(recorder.summary()), flush=True)
    return 0


if __name__ == "__main__":
    cli.run(main)
