"""The arm node with a fake driver, over real Zenoh sessions: commands, holds, estop, services, clocks."""

from __future__ import annotations

import argparse
import functools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from bus_fakes import HOME, FakeArm, FakeCameraArm, FakeTask
from bus_helpers import (
    assert_a_stop_before_the_run_ends_it,
    hub_and_peer,
    running,
    wait_for_subscriber,
    wait_until,
)
from numpy.typing import NDArray

from stack.bus.arm_node import (
    ArmNode,
    ArmNodeConfig,
    ClockMode,
    DrivingTask,
    EpisodeTask,
    add_arm_arguments,
    arm_config_from_args,
)
from stack.bus.exceptions import BusError, Problem, ServiceError
from stack.bus.messages import ESTOP, EVENT, IMAGE, JOINT_COMMAND, JOINT_STATE, TARGET, StampedJointCommand
from stack.bus.node import Node, call
from stack.drivers.interface import (
    ArmDriver,
    DriverError,
    JointCommand,
    JointState,
    LifecycleError,
    LifecycleState,
)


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
    config: ArmNodeConfig, driver: ArmDriver | None = None, task: bool | EpisodeTask = False
) -> Iterator[Harness]:
    hub, peer = hub_and_peer()
    fake = driver if driver is not None else FakeArm()
    assert isinstance(fake, FakeArm)
    episodes = FakeTask(fake) if task is True else task or None
    arm = ArmNode(fake, config, hub, task=episodes)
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


@dataclass
class GatedArm(FakeArm):
    """A FakeArm whose steps wait while ``gate`` is closed: the node's loop is busy in a step."""

    gate: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.gate.set()

    def step(self) -> None:
        self.gate.wait(timeout=10.0)
        super().step()


def test_an_estop_released_and_engaged_while_the_loop_is_busy_stays_engaged() -> None:
    """The release is the loop's to act on, after the engage that followed it was latched."""
    driver = GatedArm()
    with running_arm(ArmNodeConfig(period=0.02, watchdog=1.0), driver) as h:
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        assert wait_until(lambda: "estop" in h.holds())
        driver.gate.clear()
        time.sleep(0.1)  # the loop is now in a step
        h.client.session.put(h.client.keys.estop, ESTOP.encode(False))
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        time.sleep(0.3)  # both arrive while it waits
        driver.gate.set()
        assert wait_until(lambda: len([e for e in h.events if e["event"] == "estop"]) >= 3)
        engaged = [e["engaged"] for e in h.events if e["event"] == "estop"]
        assert engaged[-1] is True and h.arm.estop.engaged
        held = h.states[-1].positions.copy()
        stream(h, GOAL, 0.3)
        np.testing.assert_allclose(h.states[-1].positions, held, atol=1e-12)


def test_a_malformed_estop_engages_the_stop() -> None:
    with running_arm(ArmNodeConfig(period=0.02, watchdog=1.0)) as h:
        stream(h, GOAL, 0.2)
        h.client.session.put(h.client.keys.estop, b"\x00\x01\x00\x00\x02")  # a Bool of 2
        assert wait_until(lambda: "estop" in h.holds())
        assert "malformed estop" in h.arm.estop.reason
        held = h.states[-1].positions.copy()
        stream(h, HOME, 0.3)
        np.testing.assert_allclose(h.states[-1].positions, held, atol=1e-12)
        h.client.session.put(h.client.keys.estop, ESTOP.encode(False))
        assert wait_until(lambda: not h.arm.estop.engaged)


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


@dataclass
class Simulator(FakeArm):
    """A FakeArm that says how long its step is, as SimDriver does."""

    @property
    def control_period(self) -> float:
        return 0.048


def test_realtime_warns_when_a_tick_steps_the_simulator_faster_than_the_wall_clock(
    caplog: pytest.LogCaptureFixture,
) -> None:
    hub, _ = hub_and_peer()
    for period, warned in ((0.02, True), (0.048, False)):
        caplog.clear()
        ArmNode(Simulator(), ArmNodeConfig(period=period), hub).close()
        assert ("runs 2.40 x the wall clock (--period 0.048" in caplog.text) == warned, caplog.text


def test_target_is_published_at_each_reset() -> None:
    with running_arm(ArmNodeConfig(period=0.02), FakeCameraArm(), task=True) as h:
        targets: list[np.ndarray] = []
        h.client.subscribe(h.client.keys.target, TARGET, lambda s: targets.append(s.value.position))
        assert wait_for_subscriber(h.arm.node.session, h.client.keys.target)
        call(h.client.session, h.client.keys.srv_reset, {"seed": 1})
        assert wait_until(lambda: targets)
        np.testing.assert_array_equal(targets[0], [0.5, 0.0, 0.1])


SQUEEZE = HOME + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
"""The set-point of FakeGrasp's phase (gripper closed), unlike any command the tests stream."""


@dataclass
class RecordingArm(FakeArm):
    """A FakeArm that keeps every set-point it was sent."""

    sent: list[tuple[float, float]] = field(default_factory=list)
    """(joint 6 [rad], gripper) of each set-point, in order."""

    def _write(self, command: JointCommand) -> None:
        super()._write(command)
        self.sent.append((float(command.positions[5]), float(command.gripper)))


@dataclass
class FakeGrasp:
    """A DrivingTask: after ``reach`` steps it drives the arm to SQUEEZE for ``periods`` periods."""

    arm: FakeArm
    reach: int = 5
    periods: int = 10
    paced: bool = False
    steps: int = 0
    driven: int = 0
    started: bool = False
    phase_stamps: list[float] = field(default_factory=list)
    """Stamps of the states after each period of the phase."""

    @property
    def driving(self) -> bool:
        return self.started and self.driven < self.periods

    def reset(self, seed: int | None) -> dict[str, Any]:
        self.arm.reset(seed)
        self.steps, self.driven, self.started = 0, 0, False
        self.phase_stamps.clear()
        return {}

    def after_step(self, state: JointState) -> dict[str, Any] | None:
        if not self.started:
            self.steps += 1
            if self.steps < self.reach:
                return None
            self.started = True
            self.arm.send(JointCommand(SQUEEZE, 0.0))
            if self.paced:
                return None
            for _ in range(self.periods):
                self.arm.step()
            self.driven = self.periods
            return {"success": True, "driven": self.driven}
        self.driven += 1
        self.phase_stamps.append(state.stamp)
        if self.driven < self.periods:
            self.arm.send(JointCommand(SQUEEZE, 0.0))
            return None
        return {"success": True, "driven": self.driven}

    def abort(self, reason: str) -> dict[str, Any]:
        self.driven = self.periods
        return {"success": False, "aborted": reason}


def ended(h: Harness) -> list[dict[str, Any]]:
    return [e for e in list(h.events) if e["event"] == "episode_end"]


def test_realtime_a_task_drives_its_phase_a_tick_at_a_time_while_commands_wait() -> None:
    driver = RecordingArm()
    task = FakeGrasp(driver, reach=15)
    assert isinstance(task, DrivingTask)
    with running_arm(ArmNodeConfig(period=0.02, watchdog=2.0), driver, task) as h:
        assert task.paced, "the node paces a driving task in real time"
        call(h.client.session, h.client.keys.srv_reset, {"seed": 0})
        assert wait_until(lambda: any(e["event"] == "episode_start" for e in h.events))
        deadline = time.monotonic() + 10.0
        while not ended(h) and time.monotonic() < deadline:  # the policy sends throughout the phase
            h.command(GOAL)
            time.sleep(0.01)
        assert ended(h) and ended(h)[-1]["success"] is True and ended(h)[-1]["driven"] == task.periods
        # Every period of the phase was published as it happened.
        assert len(task.phase_stamps) == task.periods
        assert wait_until(lambda: set(task.phase_stamps) <= {state.stamp for state in h.states})
        # From the phase's start, the task's set-points and then the hold where the arm is (gripper
        # closed as the task left it) only: none of the streamed commands (joint 6 at 0, gripper open).
        start = driver.sent.index((SQUEEZE[5], 0.0))
        assert start > 0 and all(q6 > 0.19 and gripper == 0.0 for q6, gripper in driver.sent[start:])
        assert wait_until(lambda: "episode_over" in h.holds())
        np.testing.assert_allclose(h.states[-1].positions, SQUEEZE, atol=1e-2)
        # Only the ticks before the phase are the policy's.
        assert 0 < call(h.client.session, h.client.keys.srv_status)["control_ticks"] <= task.reach


def test_realtime_the_estop_ends_a_phase_the_task_drives() -> None:
    driver = RecordingArm()
    task = FakeGrasp(driver, periods=10_000)
    with running_arm(ArmNodeConfig(period=0.02, watchdog=2.0), driver, task) as h:
        call(h.client.session, h.client.keys.srv_reset, {"seed": 0})
        assert wait_until(lambda: any(e["event"] == "episode_start" for e in h.events))
        stream(h, GOAL, 0.1, period=0.01)
        assert wait_until(lambda: task.driven >= 3)  # the fake's gripper has closed by now
        assert call(h.client.session, h.client.keys.srv_status)["task_drives"] is True
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        assert wait_until(lambda: ended(h))
        assert ended(h)[-1]["success"] is False and ended(h)[-1]["aborted"] == "estop"
        assert not task.driving and task.driven == task.periods
        assert wait_until(lambda: "estop" in h.holds())
        held = h.states[-1].positions.copy()
        time.sleep(0.1)
        np.testing.assert_allclose(h.states[-1].positions, held, atol=1e-9)  # holds where it was
        assert driver.sent[-1][1] == pytest.approx(0.0), "the hold keeps the task's gripper"


def test_lockstep_runs_a_task_driven_phase_within_the_step() -> None:
    driver = RecordingArm()
    task = FakeGrasp(driver)
    with running_arm(ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=5.0), driver, task) as h:
        assert not task.paced
        reply = call(h.client.session, h.client.keys.srv_reset, {"seed": 0})
        assert wait_until(lambda: h.states[-1].stamp == reply["stamp"])  # commands answer this state
        for _ in range(task.reach):
            count = len(h.states)
            h.command(GOAL)
            assert wait_until(functools.partial(more_than, h.states, count))
        assert wait_until(lambda: ended(h))
        assert ended(h)[-1]["driven"] == task.periods and ended(h)[-1]["steps"] == task.reach
        assert driver.time == pytest.approx((task.reach + task.periods) * driver.period)


def test_lockstep_waits_idle_for_the_reset_after_an_episode() -> None:
    """After the episode the loop blocks on its inbox (it spun a core at 100 % until the reset)."""
    driver = RecordingArm()
    task = FakeGrasp(driver, reach=2, periods=2)
    with running_arm(ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=0.1), driver, task) as h:
        reply = call(h.client.session, h.client.keys.srv_reset, {"seed": 0})
        assert wait_until(lambda: h.states[-1].stamp == reply["stamp"])
        for _ in range(task.reach):
            count = len(h.states)
            h.command(GOAL)
            assert wait_until(functools.partial(more_than, h.states, count))
        assert wait_until(lambda: ended(h))
        time.sleep(0.3)  # past the watchdog
        cpu = time.process_time()
        time.sleep(1.0)
        assert time.process_time() - cpu < 0.5  # this process's CPU over 1 s of waiting


def test_a_stop_before_the_run_ends_it_at_once() -> None:
    hub, _ = hub_and_peer()
    arm = ArmNode(FakeArm(), ArmNodeConfig(period=0.02), hub)
    try:
        assert_a_stop_before_the_run_ends_it(arm)
    finally:
        arm.close()


def test_realtime_a_phase_that_starts_under_the_estop_ends_without_moving_the_arm() -> None:
    driver = RecordingArm()
    task = FakeGrasp(driver, reach=10)  # the task counts held ticks too: it starts while e-stopped
    with running_arm(ArmNodeConfig(period=0.02, watchdog=2.0), driver, task) as h:
        reply = call(h.client.session, h.client.keys.srv_reset, {"seed": 0})
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        assert wait_until(lambda: ended(h))
        assert task.started and ended(h)[-1]["aborted"] == "estop"
        start = driver.sent.index((SQUEEZE[5], 0.0))
        assert driver.sent[start + 1][1] == 1.0, "the hold replaced the phase's set-point"
        time.sleep(0.1)
        episode = [state.positions for state in list(h.states) if state.stamp >= reply["stamp"]]
        assert len(episode) > task.reach
        np.testing.assert_array_equal(episode[-1], episode[0])  # never stepped toward SQUEEZE


def test_the_period_defaults_to_a_simulators_step() -> None:
    parser = argparse.ArgumentParser()
    add_arm_arguments(parser)
    assert arm_config_from_args(parser.parse_args([]), Simulator()).period == 0.048
    assert arm_config_from_args(parser.parse_args([]), FakeArm()).period == ArmNodeConfig().period
    assert arm_config_from_args(parser.parse_args(["--period", "0.02"]), Simulator()).period == 0.02


def test_realtime_a_command_answering_a_long_gone_state_is_dropped() -> None:
    """A lagging node or a replayed recording answers states the arm has long left."""
    config = ArmNodeConfig(period=0.02, watchdog=0.3)
    with running_arm(config) as h:
        old = h.states[0].stamp
        assert wait_until(lambda: h.states[-1].stamp > old + config.watchdog + 0.1)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            h.command(GOAL, stamp=old)
            time.sleep(0.02)
        assert "resume" not in [e["event"] for e in h.events]
        np.testing.assert_array_equal(h.driver.read_state().positions, HOME)
        status = call(h.client.session, h.client.keys.srv_status)
        assert status["commands"] == 0
        stream(h, GOAL, 0.5)  # fresh ones are followed
        np.testing.assert_allclose(h.states[-1].positions, GOAL, atol=1e-3)


@dataclass
class LeadingArm(FakeArm):
    """A FakeArm whose set-point leads the measured position, as RSI's correction does."""

    lead: NDArray[np.float64] | None = None

    holds: int = 0

    def hold(self) -> NDArray[np.float64] | None:
        if self.lead is None:
            raise DriverError("no hold point while the link is down")
        self.holds += 1
        self.setpoint = self.lead.copy()
        return self.lead


@pytest.mark.parametrize("lead", [HOME + 0.05, None], ids=["driver-hold-point", "no-hold-point"])
def test_the_estop_holds_at_the_drivers_hold_point_where_it_has_one(lead) -> None:
    driver = LeadingArm(lead=lead)
    with running_arm(ArmNodeConfig(period=0.02, watchdog=1.0), driver=driver) as h:
        stream(h, GOAL, 0.3)
        h.client.session.put(h.client.keys.estop, ESTOP.encode(True))
        assert wait_until(lambda: "estop" in h.holds())
        time.sleep(0.1)
        measured = h.states[-1].positions
        expected = lead if lead is not None else measured  # the measured one, with a warning
        np.testing.assert_allclose(h.driver.setpoint, expected, atol=1e-3)
        writes = h.driver.writes
        time.sleep(0.1)
        # Held by the driver, the node sends it no set-point; else it sends the measured one each tick.
        assert (h.driver.writes == writes) == (lead is not None)
        assert driver.holds == (1 if lead is not None else 0)


@dataclass
class TrippingArm(FakeArm):
    """A FakeArm whose link trips after ``trip_after`` writes: the driver goes inactive by itself."""

    trip_after: int = 5
    tripped: bool = False
    link_down: bool = False

    def _write(self, command: JointCommand) -> None:
        if self.writes >= self.trip_after and not self.tripped:
            self.tripped, self.state = True, LifecycleState.INACTIVE
            raise LifecycleError("the link missed too many cycles")
        super()._write(command)

    def _on_activate(self) -> None:
        if self.link_down:
            raise LifecycleError("the link is down")
        if self.tripped:  # armed again: no second trip
            self.tripped, self.trip_after = False, 10**9

    def diagnostics(self) -> dict[str, int | float | str | bool]:
        return {"tripped": self.tripped}


def test_a_driver_that_tripped_holds_says_so_in_status_and_a_reset_arms_it_again() -> None:
    driver = TrippingArm()
    with running_arm(ArmNodeConfig(period=0.02, watchdog=1.0), driver=driver) as h:
        stream(h, GOAL, 0.4)
        assert wait_until(lambda: "driver_error" in h.holds()), h.events
        status = call(h.client.session, h.client.keys.srv_status)
        assert status["driver"] == {"state": "inactive", "tripped": True}
        driver.link_down = True
        with pytest.raises(ServiceError, match="the link is down"):
            call(h.client.session, h.client.keys.srv_reset, {})
        driver.link_down = False
        call(h.client.session, h.client.keys.srv_reset, {})
        assert call(h.client.session, h.client.keys.srv_status)["driver"] == {
            "state": "active",
            "tripped": False,
        }
        stream(h, GOAL, 0.6)
        np.testing.assert_allclose(h.states[-1].positions, GOAL, atol=1e-3)


@dataclass
class ThreadRecordingArm(FakeArm):
    """A FakeArm that notes which thread reads its link's counters."""

    threads: list[str] = field(default_factory=list)

    def diagnostics(self) -> dict[str, int | float | str | bool]:
        self.threads.append(threading.current_thread().name)
        return {"reads": len(self.threads)}


def test_the_nodes_own_status_query_leaves_the_driver_to_the_loop_thread() -> None:
    """srv/nodes/<name> is answered on a Zenoh thread; only the loop thread may read the driver."""
    driver = ThreadRecordingArm()
    with running_arm(ArmNodeConfig(period=0.02), driver=driver) as h:
        first = call(h.client.session, h.client.keys.srv_status)
        info = call(h.client.session, h.client.keys.node_status("arm"))
        assert first["driver"] == info["driver"] == {"state": "active", "reads": 1}
        loop = driver.threads[0]
        call(h.client.session, h.client.keys.srv_status)
        call(h.client.session, h.client.keys.node_status("arm"))
        assert driver.threads == [loop, loop]
