"""``python -m stack.policy.launch``: the closed loop over the bus, N episodes, the success count.

Starts three processes on loopback, as they would run on a robot: the simulator as the arm node
(``stack.sim_dart.run``, lockstep), the IK controller (``stack.bus.ik_node``) and the trained
policy (``stack.policy.serve``); then resets the arm node episode by episode over the reset
service and counts the grasps that its ``episode_end`` events report. The episodes are the
evaluation's held-out ones, so the count is comparable with ``python -m stack.policy.evaluate``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stack import cli
from stack.bus.ik_node import ik_arguments
from stack.bus.launch import NodeProcess, free_endpoint, wait_for_nodes
from stack.bus.messages import EVENT
from stack.bus.node import HelpFormatter, Node, call
from stack.bus.session import BusConfig
from stack.policy.evaluate import SHIPPED_CHECKPOINT, episode_seeds
from stack.policy.exceptions import CheckpointError, PolicyError
from stack.policy.serve import load_servable


def node_commands(checkpoint: Path) -> dict[str, list[str]]:
    """The three nodes' command lines after the interpreter, before their bus options.

    The IK node is given the task's IK settings, so it solves as ``ArmGraspEnv`` does.
    """
    from stack.policy.env import EnvConfig

    return {
        "arm": ["-m", "stack.sim_dart.run", "--clock", "lockstep", "--depth"],
        "ik": ["-m", "stack.bus.ik_node", *ik_arguments(EnvConfig().task_ik)],
        "policy": ["-m", "stack.policy.serve", "--checkpoint", str(checkpoint)],
    }


class ClosedLoop:
    """The three node processes and a client node that drives episodes through them."""

    def __init__(self, checkpoint: Path, logs: Path, namespace: str = "stack/arm0") -> None:
        endpoints = [free_endpoint() for _ in range(3)]
        commands = node_commands(checkpoint)
        self.logs = logs
        self.processes: dict[str, NodeProcess] = {}
        self.ended: dict[int, dict[str, Any]] = {}
        self._condition = threading.Condition()
        try:
            for index, (name, argv) in enumerate(commands.items()):
                argv = [*argv, "--namespace", namespace, "--listen", endpoints[index]]
                for endpoint in endpoints[:index]:
                    argv += ["--connect", endpoint]
                self.processes[name] = NodeProcess(name, argv, logs / f"{name}.log").start()
            self.client = Node("launcher", BusConfig(connect=tuple(endpoints), namespace=namespace))
            self.client.subscribe(self.client.keys.events, EVENT, self._on_event)
        except BaseException:  # Ctrl-C or a failure half-way: no node process is left behind
            self._stop_nodes()
            raise

    def _on_event(self, sample: Any) -> None:
        event = sample.value
        if event.get("event") == "episode_end":
            with self._condition:
                self.ended[int(event["episode"])] = event
                self._condition.notify_all()

    def wait_until_up(self, timeout: float) -> None:
        """Return once all three nodes are on the bus; raise naming the one that died."""
        deadline = time.monotonic() + timeout
        while True:
            dead = [p for p in self.processes.values() if not p.running()]
            if dead:
                raise PolicyError(f"the {dead[0].name} node exited; see its log {dead[0].log}")
            try:
                wait_for_nodes(self.client.session, self.client.keys, list(self.processes), timeout=1.0)
                return
            except Exception:
                if time.monotonic() > deadline:
                    raise

    def episode(self, seed: int, timeout: float) -> dict[str, Any]:
        """Run one episode from ``seed``; its ``episode_end`` event."""
        reply = call(self.client.session, self.client.keys.srv_reset, {"seed": seed}, timeout=30)
        number = int(reply["episode"])
        with self._condition:
            if not self._condition.wait_for(lambda: number in self.ended, timeout):
                raise PolicyError(
                    f"episode {number} (seed {seed}) did not end within {timeout} s; "
                    f"see the node logs in {self.logs}"
                )
            return self.ended[number]

    def close(self) -> None:
        self._stop_nodes()
        self.client.close()

    def _stop_nodes(self) -> None:
        for process in reversed(self.processes.values()):
            process.stop(timeout=5)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m stack.policy.launch",
        description="Run the closed loop over Zenoh (sim, IK and policy nodes as processes) for N "
        "held-out episodes and print the grasp successes.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT, help="policy checkpoint")
    parser.add_argument("--episodes", type=int, default=10, help="episodes to run")
    parser.add_argument("--seed", type=int, default=0, help="test seed of the held-out episodes")
    parser.add_argument(
        "--logs", type=Path, help="folder for the nodes' logs (default: a temp one, kept only if a run fails)"
    )
    parser.add_argument("--timeout", type=float, default=120.0, help="longest wait for one episode [s]")
    args = parser.parse_args(argv)
    try:
        load_servable(args.checkpoint)  # a missing, damaged or other task's file: before any node starts
    except CheckpointError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    logs = args.logs if args.logs is not None else Path(tempfile.mkdtemp(prefix="stack-loop-"))
    logs.mkdir(parents=True, exist_ok=True)
    kept = "" if args.logs is not None else ", kept if the run fails"
    print(f"starting the sim, IK and policy nodes (logs in {logs}{kept})", flush=True)
    successes = done = 0
    try:
        loop = ClosedLoop(args.checkpoint, logs)
    except KeyboardInterrupt:
        print("interrupted while the nodes started", file=sys.stderr)
        return 130
    try:
        loop.wait_until_up(timeout=60)
        print(f"{'episode':>7} {'seed':>10} {'steps':>5} {'outcome':>13} {'grasp':>6}")
        for i, seed in enumerate(episode_seeds(args.seed, args.episodes)):
            end = loop.episode(seed, args.timeout)
            done += 1
            successes += bool(end.get("success"))
            grasp = "yes" if end.get("success") else "no"
            print(f"{i + 1:>7} {seed:>10} {end.get('steps', 0):>5} {end.get('outcome', '?'):>13} {grasp:>6}")
    except PolicyError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"interrupted: {successes}/{done} grasps over the bus so far; logs in {logs}", file=sys.stderr)
        return 130
    finally:
        loop.close()
    print(f"{successes}/{args.episodes} grasps over the bus ({args.checkpoint})")
    if args.logs is None:  # a clean run's logs say nothing a failed one's would
        shutil.rmtree(logs, ignore_errors=True)
    return 0


if __name__ == "__main__":
    cli.run(main)
