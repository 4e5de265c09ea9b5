"""``python -m stack.bus.tools.reset``: start the arm node's next episode, and optionally wait for its end.

The arm node runs an episode from each call of its reset service (``srv/reset``) and then holds
until the next one; this tool makes that call, prints the reply (episode number, seed, stamp, and
what the task adds) as one JSON line and, with ``--wait``, the ``episode_end`` event as a second.
``python -m stack.policy.launch`` drives whole series of episodes the same way.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Sequence
from typing import Any

from stack import cli
from stack.bus.exceptions import ServiceError
from stack.bus.messages import EVENT
from stack.bus.node import Received, call
from stack.bus.tools.common import emit, tool_node, tool_parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = tool_parser("reset", __doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--seed", type=int, help="episode seed (>= 0; default: the arm node's next)")
    parser.add_argument("--wait", action="store_true", help="also wait for the episode's end and print it")
    parser.add_argument("--timeout", type=float, default=120.0, help="longest wait for the end [s]")
    args = parser.parse_args(argv)
    if args.seed is not None and args.seed < 0:
        parser.error(f"--seed {args.seed}: give a seed >= 0")
    node = tool_node("reset", args)
    ended: dict[int, dict[str, Any]] = {}
    arrived = threading.Condition()

    def on_event(sample: Received[dict[str, Any]]) -> None:
        if sample.value.get("event") == "episode_end":
            with arrived:
                ended[int(sample.value.get("episode", -1))] = sample.value
                arrived.notify_all()

    try:
        node.subscribe(node.keys.events, EVENT, on_event)
        request = {} if args.seed is None else {"seed": args.seed}
        try:
            reply = call(node.session, node.keys.srv_reset, request, timeout=10.0)
        except ServiceError as error:
            print(f"reset: {error}", file=sys.stderr)
            return 2
        emit(json.dumps(reply))
        if args.wait:
            episode = int(reply["episode"])
            with arrived:
                if not arrived.wait_for(lambda: episode in ended, args.timeout):
                    print(f"reset: episode {episode} did not end within {args.timeout} s", file=sys.stderr)
                    return 1
            emit(json.dumps(ended[episode]))
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    cli.run(main)
