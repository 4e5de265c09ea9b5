"""The arm node with a fake driver, over real Zenoh sessions: commands, holds, estop, services, clocks."""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from bus_fakes import HOME, FakeArm, FakeCameraArm, FakeTask
from bus_helpers import hub_and_peer, running, wait_for_subscriber, wait_until

from stack.bus.arm_node import ArmNode, ArmNodeConfig, ClockMode
from stack.bus.exceptions import BusError, Problem, ServiceError
from stack.bus.messages import ESTOP, EVENT, IMAGE, JOINT_COMMAND, JOINT_STATE, TARGET, StampedJointCommand
from stack.bus.node import Node, call
from stack.drivers.interface import ArmDriver, JointState


@dataclass
class Harness:
    arm: ArmNode
    driver: FakeArm
    client: Node
    events: list[dict[str, Any]] = field(default_factory=list)
    states: list[JointState] = field(default_factory=list)
    images: list[float] = field(default_factory=list)

    def holds(self) -> list[str]:
        return [e["reason"] for e in list(self.events) if e["event"] == "hold"]

    def resumes(self) -> int:
        return sum(e["event"] == "resume" for e in list(self.events))

    def command(self, q: np.ndarray, stamp: float | None = None) -> None:
        stamp = self.states[-1].stamp if stamp is None else stamp
        self.client.session.put(
            self.client.keys.cmd_joint, JOINT_COMMAND.encode(StampedJointCommand(q, 1.0, stamp))
        )


@contextmanager
def running_arm(
    config: ArmNodeConfig, driver: ArmDriver | None = None, task: bool = False
) -> Iterator[Harness]:
    hub, peer = hub_and_peer()
    fake = driver if driver is not None else FakeArm()
    assert isinstance(fake, FakeArm)
    arm = ArmNode(fake, config, hub, task=FakeTask(fake) if task else None)
    client = Node("client", peer)
    harness = Harness(arm, fake, client)
    keys = client.keys
    client.subscribe(keys.events, EVENT, lambda s: harness.events.append(s.value))
    client.subscribe(keys.joint_states, JOINT_STATE, lambda s: harness.states.append(s.value))
    client.subscribe(keys.camera_image, IMAGE, lambda s: harness.images.append(s.value.stamp))
    with running(arm, client):
        assert wait_for_subscriber(client.session, keys.cmd_joint)
        assert wait_until(lambda: harness.states)
        yield harness


def stream(harness: Harness, q: np.ndarray, seconds: float, period: float = 0.02) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        harness.command(q)
        time.sleep(period)


def more_than(items: list[Any], count: int) -> bool:
    return len(items) > count


GOAL = HOME + np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])


def test_realtime_arm_follows_commands_and_holds_on_the_watchdog() -> None:
    config = ArmNodeConfig(period=0.02, watchdog=0.3)
    with running_arm(config) as h:
        assert h.holds() == [] or h.holds()[0] == "no_command"
        stream(h, GOAL, 0.6)
        np.testing.assert_allclose(h.states[-1].positions, GOAL, atol=1e-3)
        assert h.resumes() >= 1
        streamed = call(h.client.session, h.client.keys.srv_status)
        assert 10 < streamed["fresh_ticks"] <= streamed["control_ticks"]
        stopped = time.monotonic()
        assert wait_until(lambda: "watchdog" in h.holds(), timeout=config.watchdog + 1.5)
        assert time.monotonic() - stopped < config.watchdog + 1.5
        silent = call(h.client.session, h.client.keys.srv_status)  # ticks go on, none of them fresh
        assert silent["fresh_ticks"] <= streamed["fresh_ticks"] + 2
        assert silent["control_ticks"] >= streamed["control_ticks"] + 10
        held = h.states[-1].positions.copy()
        time.sleep(0.2)
        np.testing.assert_array_equal(h.states[-1].positions, held)  # holds still
        resumes = h.resumes()
        stream(h, HOME, 0.5)
        assert h.resumes() == resumes + 1
        np.testing.assert_allclose(h.states[-1].positions, HOME, atol=1e-3)
        status = call(h.client.session, h.client.keys.srv_status)
        assert status["clock"] == "realtime" and status["commands"] > 10


def test_estop_holds_until_released_and_a_new_command_comes() -> None:
    with running_arm(ArmNodeConfig(period=0.02, watchdog=1.0)) as h:
        stream(h, GOAL, 0.3)
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        assert wait_until(lambda: "estop" in h.holds())
        held = h.states[-1].positions.copy()
        stream(h, HOME, 0.3)
        np.testing.assert_allclose(h.states[-1].positions, held, atol=1e-12)
        assert h.arm.node.drops.count(h.client.keys.cmd_joint, Problem.STALE) > 0
        assert call(h.client.session, h.client.keys.srv_status)["estop"] is True
        h.client.session.put(h.client.keys.estop, ESTOP.encode(False))
        assert wait_until(lambda: any(e["event"] == "estop" and not e["engaged"] for e in h.events))
        stream(h, HOME, 0.4)
        np.testing.assert_allclose(h.states[-1].positions, HOME, atol=1e-3)


def test_an_invalid_command_holds_until_a_valid_one() -> None:
    with running_arm(ArmNodeConfig(period=0.02, watchdog=2.0)) as h:
        stream(h, GOAL, 0.3)
        bad = JOINT_COMMAND.encode(StampedJointCommand(np.full(6, np.nan), 1.0, h.states[-1].stamp))
        h.client.session.put(h.client.keys.cmd_joint, bad)
        assert wait_until(lambda: "invalid_command" in h.holds())
        held = h.states[-1].positions.copy()
        time.sleep(0.1)
        np.testing.assert_array_equal(h.states[-1].positions, held)
        assert h.arm.node.drops.count(h.client.keys.cmd_joint, Problem.NAN) == 1
        stream(h, HOME, 0.4)
        np.testing.assert_allclose(h.states[-1].positions, HOME, atol=1e-3)


def test_reset_starts_an_episode_and_refuses_a_bad_seed() -> None:
    with running_arm(ArmNodeConfig(period=0.02), task=True) as h:
        reply = call(h.client.session, h.client.keys.srv_reset, {"seed": 4})
        assert reply["episode"] == 1 and reply["seed"] == 4 and reply["target"] == [0.5, 0.0, 0.1]
        rng = np.random.default_rng(4)
        expected = HOME + rng.uniform(-0.1, 0.1, 6)
        assert wait_until(lambda: np.allclose(h.states[-1].positions, expected))
        # The event and the service reply travel separately; the reply may come first.
        assert wait_until(lambda: any(e["event"] == "episode_start" for e in h.events))
        starts = [e for e in h.events if e["event"] == "episode_start"]
        assert starts[-1]["stamp"] == reply["stamp"]
        with pytest.raises(ServiceError, match="non-negative integer"):
            call(h.client.session, h.client.keys.srv_reset, {"seed": -3})
        status = call(h.client.session, h.client.keys.srv_status)
        assert status["episode"] == 1 and status["hold_reason"] == "no_command"


def test_lockstep_steps_once_per_command_for_the_current_state() -> None:
    with running_arm(ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=5.0), FakeCameraArm()) as h:
        first = h.states[-1]
        time.sleep(0.3)
        assert h.states[-1].stamp == first.stamp  # no command, no step
        for i in range(5):
            count = len(h.states)
            h.command(GOAL)
            assert wait_until(functools.partial(more_than, h.states, count))
            assert h.driver.time == pytest.approx((i + 1) * 0.05)
        assert h.arm.commands == 5
        h.command(GOAL, stamp=first.stamp)  # answers an old state: dropped
        assert wait_until(lambda: h.arm.node.drops.count(problem=Problem.STALE) == 1)
        assert h.arm.commands == 5
        assert h.images and h.images[-1] == h.states[-1].stamp


def test_lockstep_republishes_the_state_while_nobody_answers() -> None:
    with running_arm(ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=0.2), FakeCameraArm()) as h:
        count = len(h.states)
        assert wait_until(lambda: len(h.states) >= count + 3, timeout=3)
        assert len({s.stamp for s in h.states}) == 1
        h.command(GOAL)
        assert wait_until(lambda: "watchdog" in h.holds(), timeout=3)


def test_lockstep_needs_a_driver_that_steps() -> None:
    class Hardware(FakeArm):
        step = None  # type: ignore[assignment]

    hub, _ = hub_and_peer()
    with pytest.raises(BusError, match="--clock realtime"):
        ArmNode(Hardware(), ArmNodeConfig(clock=ClockMode.LOCKSTEP), hub)


def test_target_is_published_at_each_reset() -> None:
    with running_arm(ArmNodeConfig(period=0.02), FakeCameraArm(), task=True) as h:
        targets: list[np.ndarray] = []
        h.client.subscribe(h.client.keys.target, TARGET, lambda s: targets.append(s.value.position))
        assert wait_for_subscriber(h.arm.node.session, h.client.keys.target)
        call(h.client.session, h.client.keys.srv_reset, {"seed": 1})
        assert wait_until(lambda: targets)
        np.testing.assert_array_equal(targets[0], [0.5, 0.0, 0.1])
