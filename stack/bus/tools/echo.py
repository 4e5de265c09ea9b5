"""``python -m stack.bus.tools.echo KEY``: print the samples on a key, decoded, one per line.

KEY is a suffix of the namespace (``joint_states``, ``camera/image``, ``events``, ``camera/**``)
or a full key expression. Each line shows the key, the sequence number, the ROS 2 message as rosbags
decodes it (long arrays such as image pixels summarized unless ``--full``) and, for a sample that
a node would drop, why. ``--json`` prints one JSON object per line instead (strict JSON: a NaN
or infinity in a sample that a node would drop is written as the string ``"nan"``, ``"inf"``).
"""

from __future__ import annotations

import json
import math
import queue
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from stack import cli
from stack.bus.messages import JsonCodec, unpack_attachment
from stack.bus.tools.common import (
    SilenceHint,
    check,
    codec_of,
    emit,
    ros_message,
    stop_on_signals,
    to_plain,
    tool_node,
    tool_parser,
)


def describe(keys: Any, key: str, payload: bytes, attachment: bytes | None, full: bool) -> dict[str, Any]:
    """The record echo prints for one sample."""
    stamp = unpack_attachment(attachment)
    record: dict[str, Any] = {
        "key": key,
        "seq": stamp[0] if stamp else None,
        "sent_ns": stamp[1] if stamp else None,
    }
    codec = codec_of(keys, key)
    if codec is None:
        record |= {"type": None, "bytes": len(payload), "head": payload[:16].hex()}
        return record
    record["type"] = codec.msgtype
    error = check(codec, payload)
    record["valid"] = error is None
    if error is not None:
        record["error"] = str(error)
    if isinstance(codec, JsonCodec) and error is None:
        record["message"] = codec.decode(payload)
        return record
    try:
        record["message"] = to_plain(ros_message(codec.msgtype, payload), full=full)
    except Exception as exc:  # rosbags' own errors vary by failure; the line says what it was
        record["message"] = None
        record["error"] = record.get("error") or f"does not decode: {exc}"
    return record


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("echo", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument(
        "key", help="key suffix (joint_states, camera/image, events, ...) or full key expression"
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--full", action="store_true", help="print whole arrays (image pixels too)")
    parser.add_argument("--count", type=int, help="stop after this many samples")
    parser.add_argument("--duration", type=cli.positive_seconds, help="stop after this many seconds")
    args = parser.parse_args(argv)
    stop = stop_on_signals()
    node = tool_node("echo", args)
    key = node.keys.resolve(args.key)
    samples: queue.Queue[zenoh.Sample] = queue.Queue()
    node.session.declare_subscriber(key, samples.put)
    deadline = time.monotonic() + args.duration if args.duration is not None else float("inf")
    printed = 0
    silence = SilenceHint("echo", key, args)
    try:
        while not stop.is_set() and (args.count is None or printed < args.count):
            silence.check(printed)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                sample = samples.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                continue
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            record = describe(
                node.keys, str(sample.key_expr), sample.payload.to_bytes(), attachment, args.full
            )
            if not emit(json_line(record) if args.json else _line(record)):
                break
            printed += 1
    finally:
        node.close()
    return 0


def json_line(record: dict[str, Any]) -> str:
    """``record`` as one line of strict JSON, which jq and other JSON readers accept."""
    return json.dumps(_finite(record), allow_nan=False)


def _finite(value: Any) -> Any:
    """``value`` with each NaN or infinity as its name, a string (JSON has no such numbers)."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value


def _line(record: dict[str, Any]) -> str:
    flag = "" if record.get("valid", True) else f"  INVALID ({record['error']})"
    body = (
        json.dumps(record.get("message"), separators=(", ", ": "))
        if "message" in record
        else f"{record['bytes']} bytes"
    )
    return f"{record['key']} #{record['seq']}: {body}{flag}"


if __name__ == "__main__":
    cli.run(main)
