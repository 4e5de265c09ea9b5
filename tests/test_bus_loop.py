"""The closed loop across real processes on loopback: arm, IK and policy nodes (fakes of the
simulator, IK and policy, since these tests are about the bus).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bus_fakes import GOAL, episode_in_one_process
from bus_helpers import wait_until

from stack.bus.exceptions import BusError
from stack.bus.launch import NodeProcess, free_endpoint, wait_for_nodes
from stack.bus.messages import EVENT, JOINT_STATE
from stack.bus.node import Node, call
from stack.bus.session import BusConfig
from stack.drivers.interface import JointState

FAKES = str(Path(__file__).with_name("bus_fakes.py"))


class Loop:
    """Three node processes in a mesh and a client node that watches them."""

    def __init__(self, tmp_path: Path, arm_args: list[str]) -> None:
        self.endpoints = [free_endpoint() for _ in range(3)]
        self.tmp_path = tmp_path
        self.arm_args = arm_args
        self.processes: dict[str, NodeProcess] = {}
        self.client = Node("client", BusConfig(connect=(self.endpoints[0],)))
        self.events: list[dict[str, Any]] = []
        self.states: list[JointState] = []
        self.client.subscribe(self.client.keys.events, EVENT, lambda s: self.events.append(s.value))
        self.client.subscribe(
            self.client.keys.joint_states, JOINT_STATE, lambda s: self.states.append(s.value)
        )

    def start(self, role: str) -> None:
        index = ["arm", "ik", "policy"].index(role)
        argv = [FAKES, role, *(self.arm_args if role == "arm" else ["--duration", "120"])]
        argv += ["--listen", self.endpoints[index]]
        for endpoint in self.endpoints[:index]:
            argv += ["--connect", endpoint]
        log = self.tmp_path / f"{role}-{len(self.processes)}.log"
        self.processes[role] = NodeProcess(role, argv, log).start()

    def wait_for(self, names: list[str], timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            dead = [p.name for p in self.processes.values() if not p.running()]
            assert not dead, f"{dead} exited:\n{self.logs()}"
            try:
                wait_for_nodes(self.client.session, self.client.keys, names, timeout=1.0)
                return
            except BusError:
                if time.monotonic() > deadline:
                    raise

    def ended(self, episode: int) -> bool:
        return any(x["event"] == "episode_end" and x["episode"] == episode for x in self.events)

    def logs(self) -> str:
        return "\n".join(
            f"--- {p.log}\n{p.log.read_text()[-3000:]}" for p in self.processes.values() if p.log
        )

    def close(self) -> None:
        for process in self.processes.values():
            process.stop(timeout=5)
        self.client.close()


@contextmanager
def loop(tmp_path: Path, arm_args: list[str]) -> Iterator[Loop]:
    bus = Loop(tmp_path, arm_args)
    try:
        for role in ("arm", "ik", "policy"):
            bus.start(role)
        bus.wait_for(["arm", "ik", "policy"])
        yield bus
    except BaseException:
        print(bus.logs())
        raise
    finally:
        bus.close()


def test_lockstep_episodes_across_processes_equal_one_process_runs(tmp_path: Path) -> None:
    with loop(tmp_path, ["--clock", "lockstep", "--watchdog", "0.5", "--duration", "120"]) as bus:
        keys = bus.client.keys
        for episode, seed in enumerate((11, 12, 11), start=1):
            reply = call(bus.client.session, keys.srv_reset, {"seed": seed}, timeout=10)
            assert reply["episode"] == episode
            assert wait_until(functools.partial(bus.ended, episode), 60), bus.logs()
            result = next(x for x in bus.events if x["event"] == "episode_end" and x["episode"] == episode)
            reference = episode_in_one_process(seed)
            assert result["q"] == reference["q"]  # bit for bit, through three processes
            assert result["steps"] == reference["steps"] and result["success"] is reference["success"]


def test_a_killed_policy_makes_the_arm_hold_and_a_restarted_one_resumes(tmp_path: Path) -> None:
    watchdog = 0.3
    arm_args = ["--no-task", "--clock", "realtime", "--period", "0.02", "--watchdog", str(watchdog)]
    with loop(tmp_path, [*arm_args, "--duration", "120"]) as bus:
        keys = bus.client.keys
        assert wait_until(
            lambda: bus.states and np.allclose(bus.states[-1].positions[:3], GOAL[:3], atol=0.03), 30
        )
        holds_before = sum(e["event"] == "hold" for e in bus.events)
        bus.processes["policy"].kill()
        killed = time.monotonic()
        assert wait_until(lambda: any(e.get("reason") == "watchdog" for e in bus.events[holds_before:]), 10)
        held_after = time.monotonic() - killed
        assert held_after < watchdog + 1.0, f"hold {held_after:.2f} s after the kill"
        held = bus.states[-1].positions.copy()
        time.sleep(3 * watchdog)
        np.testing.assert_array_equal(bus.states[-1].positions, held)
        status = call(bus.client.session, keys.srv_status)
        assert status["holding"] and status["hold_reason"] == "watchdog"
        # A new start far from the goal; the arm stays there until a policy drives it again.
        call(bus.client.session, keys.srv_reset, {"seed": 3})
        assert wait_until(lambda: not np.allclose(bus.states[-1].positions[:3], GOAL[:3], atol=0.03), 10)
        resumes = sum(e["event"] == "resume" for e in bus.events)
        bus.start("policy")
        assert wait_until(lambda: sum(e["event"] == "resume" for e in bus.events) > resumes, 30), bus.logs()
        assert wait_until(lambda: np.allclose(bus.states[-1].positions[:3], GOAL[:3], atol=0.03), 30)


@pytest.mark.parametrize("flag", ["--help"])
def test_the_fake_nodes_have_help(flag: str) -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, FAKES, flag], capture_output=True, text=True, timeout=60, check=True
    )
    assert "fake nodes" in out.stdout
