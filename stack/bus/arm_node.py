"""The node that owns the arm: joint commands in, joint states (and camera images) out, and safety.

It drives any :class:`~stack.drivers.interface.ArmDriver`. Optional abilities are detected on the
driver: ``step()`` (a simulator advancing one control period), ``render()`` (a camera) and
``reset(seed)``; an :class:`EpisodeTask` adds the episode logic (where the target is, when an
episode ends and whether it succeeded) without the node knowing the task.

Clock modes:

- ``realtime``: a loop paced to the wall clock at ``period``; each tick sends the newest command
  (or the hold set-point), steps a simulator, and publishes the state.
- ``lockstep``: the arm moves only when a command arrives that answers the current state (its
  stamp equals the state's), so an episode is the same whatever the processes' timing.

A :class:`DrivingTask` may drive the arm itself through a phase of an episode (the grasp after a
reach): in lockstep within the step that starts it, in real time a control period per tick, the
node stepping and publishing (commands from the bus unused meanwhile) and the emergency stop
ending the phase.

Safety: the arm holds its position (the set-point becomes the measured position at the moment the
hold began, or, for a driver whose set-point leads it, where the driver holds it by itself:
``ArmDriver.hold``) when no command has arrived for ``watchdog`` seconds, while the emergency stop is
engaged, after an invalid command (until a valid one), and after the episode ended (until a
reset). Each change is published as a ``hold`` or ``resume`` event, and logged. A command that
answers a state more than ``watchdog`` seconds older than the current one (a lagging node, a replayed
recording) is dropped as stale. A driver that went inactive by itself (a tripped RSI link) holds
until the reset service is called, which activates it again; the status service reports the
driver's state and its link's counters.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.bus.cdr import canonical_stamp
from stack.bus.exceptions import BusError, MessageError, Problem
from stack.bus.messages import (
    ESTOP,
    IMAGE,
    JOINT_COMMAND,
    JOINT_STATE,
    TARGET,
    CameraImage,
    StampedJointCommand,
    TargetPosition,
)
from stack.bus.node import (
    Node,
    Received,
    ServiceRequest,
    add_run_arguments,
    configure_logging,
    stop_on_interrupt,
)
from stack.bus.safety import EstopLatch, Watchdog
from stack.bus.session import BusConfig, add_bus_arguments, bus_config_from_args
from stack.drivers.interface import ArmDriver, DriverError, JointCommand, JointState, LifecycleState


class ClockMode(enum.Enum):
    """How the arm node's time advances."""

    REALTIME = "realtime"
    """Paced to the wall clock."""
    LOCKSTEP = "lockstep"
    """One step per command, for reproducible evaluation."""


class HoldReason(enum.Enum):
    """Why the arm holds."""

    NO_COMMAND = "no_command"
    """No command since the start or the last reset."""
    WATCHDOG = "watchdog"
    """The last command is older than the watchdog time."""
    ESTOP = "estop"
    """The emergency stop is engaged."""
    INVALID_COMMAND = "invalid_command"
    """The last command was dropped as invalid."""
    EPISODE_OVER = "episode_over"
    """The episode ended; waiting for a reset."""
    DRIVER_ERROR = "driver_error"
    """The driver refused the last command."""


@runtime_checkable
class Stepped(Protocol):
    """A driver whose time the node advances (a simulator)."""

    def step(self) -> None:
        """Advance one control period."""


@runtime_checkable
class Camera(Protocol):
    """A driver with a camera."""

    def render(self) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """The current picture: colour (H, W, 3) uint8 and depth (H, W) float32 [m]."""


@runtime_checkable
class Resettable(Protocol):
    """A driver that starts episodes from a seed."""

    def reset(self, seed: int | None = None) -> object:
        """Start an episode from ``seed``."""


class EpisodeTask(Protocol):
    """The episode logic, given to the arm node by the entry point (it usually holds the driver)."""

    def reset(self, seed: int | None) -> dict[str, Any]:
        """Start an episode; the returned info goes into the ``episode_start`` event.

        A ``"target": [x, y, z]`` entry [m, world] is also published on the target key.
        """

    def after_step(self, state: JointState) -> dict[str, Any] | None:
        """Called after each control step; an info dict (e.g. ``{"success": True}``) ends the episode."""


@runtime_checkable
class DrivingTask(EpisodeTask, Protocol):
    """An :class:`EpisodeTask` that drives the arm itself through a phase of an episode (a grasp).

    In lockstep the phase runs within the step that starts it. In real time (``paced``) it takes a
    control period a tick: the node sends nothing of its own, steps the simulator, publishes the
    state and calls ``after_step``, which sends the phase's next set-point; so the phase is seen on
    the bus as it happens, and the emergency stop ends it within a tick (:meth:`abort`). Under the
    stop the node sends the hold before the next step, which a simulator obeys before it moves; a
    task that drove hardware this way would have to check the stop before each set-point itself.
    """

    paced: bool
    """Set by the arm node: True in real time, where a phase runs a control period per tick."""

    @property
    def driving(self) -> bool:
        """Whether a paced phase has started and not ended: the task drives the arm."""

    def abort(self, reason: str) -> dict[str, Any]:
        """End the paced phase now; returns the info that ends the episode."""


@dataclass(frozen=True)
class ArmNodeConfig:
    """Options of the arm node."""

    name: str = "arm"
    """Node name (liveliness token ``<namespace>/nodes/<name>``)."""
    clock: ClockMode = ClockMode.REALTIME
    """``realtime`` (paced to the wall clock) or ``lockstep`` (a step per command)."""
    period: float = 0.05
    """Control period [s]: the tick of the realtime loop. A simulator's ``step()`` advances its own
    control period, which this equals for the simulated time to keep to the wall clock."""
    watchdog: float = 0.5
    """Hold after this long without a command [s]; in lockstep also the state's republish interval."""
    camera: bool = True
    """Publish camera images when the driver has a camera."""
    depth: bool = False
    """Also publish the depth image."""

    def __post_init__(self) -> None:
        if not self.period > 0 or not self.watchdog > 0:
            raise BusError(f"period ({self.period} s) and watchdog ({self.watchdog} s) must be positive")


@dataclass
class _Pending:
    kind: str
    payload: Any = None


class ArmNode:
    """Serves one arm on the bus; see the module docstring for the behaviour.

    Example::

        with ArmNode(driver, ArmNodeConfig(clock=ClockMode.LOCKSTEP), BusConfig()) as arm:
            arm.run(duration=10.0)
    """

    def __init__(
        self,
        driver: ArmDriver,
        config: ArmNodeConfig | None = None,
        bus: BusConfig | None = None,
        *,
        task: EpisodeTask | None = None,
    ) -> None:
        self.driver = driver
        self.config = config if config is not None else ArmNodeConfig()
        self.task = task
        self._driving_task = task if isinstance(task, DrivingTask) else None
        if self._driving_task is not None:
            self._driving_task.paced = self.config.clock is ClockMode.REALTIME
        self._camera = driver if (self.config.camera and isinstance(driver, Camera)) else None
        self._stepped = driver if isinstance(driver, Stepped) else None
        if self.config.clock is ClockMode.LOCKSTEP and self._stepped is None:
            raise BusError(
                f"{type(driver).__name__} runs on its own clock (it has no step()); use --clock realtime"
            )
        self.node = Node(self.config.name, bus)
        self.log = self.node.log
        simulated = simulated_period(self._stepped)
        if self.config.clock is ClockMode.REALTIME and simulated is not None:
            if abs(simulated - self.config.period) > 0.01 * simulated:
                self.log.warning(
                    "each tick of %.4g s steps the simulator %.4g s: its time runs %.2f x the wall "
                    "clock (--period %.4g runs it in real time)",
                    self.config.period,
                    simulated,
                    simulated / self.config.period,
                    simulated,
                )
        keys = self.node.keys
        self.watchdog = Watchdog(self.config.watchdog)
        self.estop = EstopLatch()
        self._inbox: queue.Queue[_Pending] = queue.Queue()
        self._state_out = self.node.publisher(keys.joint_states, JOINT_STATE)
        self._image_out = self.node.publisher(keys.camera_image, IMAGE)
        self._depth_out = self.node.publisher(keys.camera_depth, IMAGE)
        self._target_out = self.node.publisher(keys.target, TARGET)
        self._command: StampedJointCommand | None = None
        self._invalid: MessageError | None = None
        self._hold: HoldReason | None = HoldReason.NO_COMMAND
        self._hold_command: JointCommand | None = None
        self._driver_holds = False
        """Whether the driver holds the arm by itself in the current hold (``ArmDriver.hold``)."""
        self._driver_report: dict[str, Any] = {"state": driver.state.value}
        """The driver's status as the loop thread last read it (see ``_driver_status``)."""
        self._state: JointState | None = None
        self._stamp_offset = 0.0
        self.episode = 0
        """Episodes started by reset (0 before the first)."""
        self.seed: int | None = None
        self.steps = 0
        """Control steps in this episode."""
        self.commands = 0
        """Commands sent to the driver since the start (realtime: the newest again each tick)."""
        self.received = 0
        """Fresh valid commands taken in since the start."""
        self.control_ticks = 0
        """Realtime ticks while commands drive the arm: from an episode's first command to its end."""
        self.fresh_ticks = 0
        """Of those, the ticks that took in a fresh command: the loop holds its rate while they are all."""
        self._episode_over = False
        self._overruns = 0
        self._stop = threading.Event()
        self._started = False
        self._early: list[_Pending] = []
        self._frames: tuple[NDArray[np.uint8], NDArray[np.float32]] | None = None
        self._episode_stamp = 0.0
        self.node.subscribe(keys.cmd_joint, JOINT_COMMAND, self._on_command, on_error=self._on_bad_command)
        self.node.subscribe(keys.estop, ESTOP, self._on_estop, on_error=self._on_bad_estop)
        self.node.info = self.status
        self.node.serve(keys.srv_reset, lambda call: self._inbox.put(_Pending("reset", call)))
        self.node.serve(keys.srv_status, lambda call: self._inbox.put(_Pending("status", call)))

    # Zenoh callbacks: hand over to the loop thread, which alone touches the driver. ------------------

    def _on_command(self, sample: Received[StampedJointCommand]) -> None:
        self._inbox.put(_Pending("command", sample.value))

    def _on_bad_command(self, key: str, error: MessageError) -> None:
        self._inbox.put(_Pending("invalid", error))

    def _on_estop(self, sample: Received[bool]) -> None:
        reason = f"estop from {sample.key}" if sample.value else None
        if reason is not None:
            self.estop.engage(reason)  # effective at the next send, before the loop wakes
        self._inbox.put(_Pending("estop", reason))

    def _on_bad_estop(self, key: str, error: MessageError) -> None:
        # What a sender meant to say on the stop channel is unknown: stop, until a valid release.
        reason = f"malformed estop on {key} ({error}); publish estop False to release"
        self.estop.engage(reason)
        self._inbox.put(_Pending("estop", reason))

    # Lifecycle ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Connect and activate the driver, and publish the first state."""
        if self._started:
            return
        self.driver.connect()
        self.driver.activate()
        self._started = True
        self._publish_state()
        self.node.event("started", clock=self.config.clock.value, period=self.config.period)

    def stop(self) -> None:
        """Make :meth:`run` return (from any thread)."""
        self._stop.set()
        self._inbox.put(_Pending("wake"))

    def close(self) -> None:
        """Deactivate and disconnect the driver and leave the bus."""
        self.stop()
        if self._started:
            self.driver.deactivate()
            self.driver.disconnect()
            self._started = False
        self.node.close()

    def __enter__(self) -> ArmNode:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # The loop -----------------------------------------------------------------------------------

    def run(self, duration: float | None = None, max_steps: int | None = None) -> None:
        """Serve until :meth:`stop`, ``duration`` [s] of wall time or ``max_steps`` control steps.

        A :meth:`stop` that comes before or while the driver starts ends the run at once.
        """
        self.start()
        deadline = time.monotonic() + duration if duration is not None else float("inf")
        start_commands = self.commands
        try:
            if self.config.clock is ClockMode.REALTIME:
                self._run_realtime(deadline, max_steps)
            else:
                self._run_lockstep(deadline, max_steps, start_commands)
        finally:
            self._stop.clear()  # for the next run

    def _run_realtime(self, deadline: float, max_steps: int | None) -> None:
        period = self.config.period
        next_tick = time.monotonic()
        ticks = 0
        while not self._stop.is_set() and time.monotonic() < deadline:
            if max_steps is not None and ticks >= max_steps:
                break
            running = not self._episode_over
            fresh = self._drain()
            if self._task_drives():
                self._task_period()
            else:
                driven = running and self._command is not None
                self._control_step(self._decide())
                if driven:
                    self.control_ticks += 1
                    self.fresh_ticks += fresh
                if self._task_drives():  # the step started a phase that the task drives
                    self._command = None  # a hold from now on keeps the task's gripper, not the policy's
            ticks += 1
            next_tick += period
            if next_tick < time.monotonic() - period:  # more than a tick behind: count it, do not catch up
                self._overruns += 1
                next_tick = time.monotonic()
            self._wait_until(min(next_tick, deadline))

    def _wait_until(self, until: float) -> None:
        """Sleep until ``until`` (monotonic [s]), handling estop, reset and status on arrival.

        Commands are kept, in order, for the next tick.
        """
        while not self._stop.is_set():
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            try:
                item = self._inbox.get(timeout=remaining)
            except queue.Empty:
                return
            if item.kind in ("command", "invalid"):
                self._early.append(item)
            else:
                self._handle(item)

    def _drain(self) -> bool:
        """Take in everything that arrived since the last tick (realtime); the newest command wins.

        Returns whether a fresh valid command came.
        """
        fresh = False
        items, self._early = self._early, []
        while True:
            try:
                items.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        for item in items:
            command = self._handle(item)
            if command is not None and not self._task_drives() and self._accept(command):
                self._command = command
                self._invalid = None
                self.received += 1
                self.watchdog.feed()
                fresh = True
        return fresh

    def _run_lockstep(self, deadline: float, max_steps: int | None, start_commands: int) -> None:
        self.watchdog.feed()  # here: time since the current state was published without an answer
        while not self._stop.is_set() and time.monotonic() < deadline:
            if max_steps is not None and self.commands - start_commands >= max_steps:
                break
            timeout = min(self.watchdog.remaining(), max(0.0, deadline - time.monotonic()))
            try:
                item = self._inbox.get(timeout=timeout)
            except queue.Empty:
                if self.watchdog.expired:
                    if not self._episode_over:
                        if self._command is not None and not self.estop.engaged:
                            self._set_hold(
                                HoldReason.WATCHDOG, f"no answer to the state for {self.config.watchdog} s"
                            )
                        # Republish, so that a node that restarted or lost a sample picks the loop up.
                        self._publish_state(republish=True)
                    self.watchdog.feed()  # also after the episode: the next wait is a watchdog long
                continue
            command = self._handle(item)
            if command is None or not self._accept(command):
                continue
            assert self._state is not None
            if command.stamp != self._state.stamp:
                self._stale(
                    f"command answers the state of {command.stamp} s, the current is {self._state.stamp} s"
                )
                continue
            self._command = command
            self._invalid = None
            self.received += 1
            self._control_step(command)
            self.watchdog.feed()

    def _accept(self, command: StampedJointCommand) -> bool:
        """Whether a valid command may be used now; counts it as stale otherwise."""
        if self._episode_over:
            self._stale("command after the episode ended; reset to start the next")
        elif command.stamp < self._episode_stamp:
            self._stale(f"command from before the reset (stamp {command.stamp} s < {self._episode_stamp} s)")
        elif self.estop.engaged:
            self._stale("command while the emergency stop is engaged")
        elif self._state is not None and self._state.stamp - command.stamp > self.config.watchdog:
            # It answers a state the arm has long left (a lagging node, a replayed recording).
            self._stale(
                f"command answers the state of {command.stamp} s, "
                f"{self._state.stamp - command.stamp:.2f} s before the current one (watchdog "
                f"{self.config.watchdog} s)"
            )
        else:
            return True
        return False

    def _stale(self, detail: str) -> None:
        self.node.drops.drop(self.node.keys.cmd_joint, MessageError(Problem.STALE, detail))

    def _handle(self, item: _Pending) -> StampedJointCommand | None:
        """Act on one inbox item; a command is returned for the caller to accept and execute."""
        if item.kind == "command":
            command: StampedJointCommand = item.payload
            return command
        if item.kind == "invalid":
            self._invalid = item.payload
            self._set_hold(HoldReason.INVALID_COMMAND, str(item.payload))
        elif item.kind == "estop":
            self._on_estop_change(item.payload)
        elif item.kind == "reset":
            self._reset(item.payload)
        elif item.kind == "status":
            self._driver_report = self._driver_status()  # here, on the loop thread
            item.payload.reply(self.status())
        return None

    def _on_estop_change(self, reason: str | None) -> None:
        """An estop message, in arrival order: engaged (its ``reason``) or released (None)."""
        if reason is not None:
            # Again: a release that arrived before this, and was handled only now, cleared the latch.
            self.estop.engage(reason)
            self._set_hold(HoldReason.ESTOP, self.estop.reason)
            self._send_hold()  # now, not at the next tick: the arm would go on for a period meanwhile
            self.node.event("estop", engaged=True)
        elif self.estop.release():
            self.node.event("estop", engaged=False)
            # Released: wait for a fresh command rather than resuming an old one.
            self._command = None
            self.watchdog.disarm()
            self._set_hold(HoldReason.NO_COMMAND, "estop released; waiting for a new command")

    def _decide(self) -> JointCommand | None:
        """The command to execute this tick, or None to hold (realtime)."""
        if self.estop.engaged:
            self._set_hold(HoldReason.ESTOP, self.estop.reason)
        elif self._episode_over:
            self._set_hold(HoldReason.EPISODE_OVER, "waiting for a reset")
        elif self._invalid is not None:
            self._set_hold(HoldReason.INVALID_COMMAND, str(self._invalid))
        elif self._command is None:
            self._set_hold(HoldReason.NO_COMMAND, "no command yet")
        elif self.watchdog.expired:
            self._set_hold(HoldReason.WATCHDOG, f"no command for {self.watchdog.age():.2f} s")
        else:
            return self._command
        return None

    def _task_drives(self) -> bool:
        return self._driving_task is not None and self._driving_task.driving and not self._episode_over

    def _task_period(self) -> None:
        """A tick of a phase the task drives (real time): step, publish, judge; the estop ends it.

        Under the estop the hold replaces the task's last set-point before the simulator steps.
        """
        assert self._driving_task is not None
        if self.estop.engaged:
            self._end_episode(self._driving_task.abort("estop"))
            self._control_step(None)
        else:
            self._control_step(None, send=False)

    def _control_step(self, command: JointCommand | None, send: bool = True) -> None:
        """Send ``command`` (hold when None; nothing unless ``send``), step one period, publish the state."""
        if send:
            self._send(command)
        if self._stepped is not None:
            self._stepped.step()
        self.steps += 1
        state = self._publish_state()
        if self.task is not None and not self._episode_over:
            info = self.task.after_step(state)
            if info is not None:
                self._end_episode(info)

    def _end_episode(self, info: dict[str, Any]) -> None:
        self._episode_over = True
        # The node's own fields win over a task's keys of the same name.
        ends = {**info, "episode": self.episode, "seed": self.seed, "steps": self.steps}
        self.node.event("episode_end", **ends)
        self._command = None  # the hold keeps the gripper as it is (closed on an object after a grasp)
        self._set_hold(HoldReason.EPISODE_OVER, "episode ended")

    def _send(self, command: JointCommand | None) -> None:
        """Send ``command`` to the driver, or the hold set-point when None (or refused)."""
        if command is not None and self.estop.engaged:
            command = None  # the latch may have closed since the decision
        if command is not None:
            try:
                self.driver.send(JointCommand(command.positions, command.gripper))
                self.commands += 1
                self._clear_hold()
            except DriverError as error:
                self._set_hold(HoldReason.DRIVER_ERROR, str(error))
                command = None
        if command is None:
            self._send_hold()

    def _send_hold(self) -> None:
        if self._hold_command is None or self._driver_holds or self.driver.state is not LifecycleState.ACTIVE:
            return  # an inactive driver holds its last set-point by itself, one that holds by itself too
        try:
            self.driver.send(self._hold_command)
        except DriverError as error:
            self.log.error("the driver refused the hold set-point: %s", error)

    def _set_hold(self, reason: HoldReason, detail: str) -> None:
        if self._hold is reason:
            return
        state = self._state
        if self._hold is None or self._hold_command is None:
            if state is not None:
                gripper = self._command.gripper if self._command is not None else state.gripper
                self._hold_command = JointCommand(self._hold_positions(state), gripper)
        self._hold = reason
        self.node.event("hold", reason=reason.value, detail=detail, stamp=state.stamp if state else None)

    def _hold_positions(self, state: JointState) -> NDArray[np.float64]:
        """Where the hold keeps the arm.

        Where an active driver holds it by itself (``ArmDriver.hold``), else at ``state``'s
        positions, which the node then sends as the set-point.
        """
        try:
            held = self.driver.hold() if self.driver.state is LifecycleState.ACTIVE else None
        except DriverError as error:
            self.log.warning("the driver cannot hold by itself (%s); holding at the measured position", error)
            held = None
        self._driver_holds = held is not None
        return state.positions.copy() if held is None else np.asarray(held, dtype=float).copy()

    def _clear_hold(self) -> None:
        if self._hold is not None:
            previous, self._hold = self._hold, None
            self._hold_command, self._driver_holds = None, False
            self.node.event("resume", after=previous.value, stamp=self._state.stamp if self._state else None)

    # State and episodes -----------------------------------------------------------------------

    def _read_state(self) -> JointState:
        """The driver's state, stamped on the node's clock (increasing across resets)."""
        raw = self.driver.read_state()
        state = dataclasses.replace(raw, stamp=canonical_stamp(raw.stamp + self._stamp_offset))
        if self._hold_command is None and self._hold is not None:
            self._hold_command = JointCommand(state.positions.copy(), state.gripper)
        self._state = state
        return state

    def _publish_state(self, republish: bool = False) -> JointState:
        """Publish the joint state (read now, or the last one again) and the camera frames."""
        state = self._state if republish and self._state is not None else self._read_state()
        self._state_out.put(state)
        if self._camera is not None:
            if not republish or self._frames is None:
                self._frames = self._camera.render()
            rgb, depth = self._frames
            self._image_out.put(CameraImage(rgb, state.stamp))
            if self.config.depth:
                self._depth_out.put(CameraImage(depth, state.stamp))
        return state

    def _reset(self, call: ServiceRequest) -> None:
        seed = call.request.get("seed")
        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
            call.fail(f"seed must be a non-negative integer, got {seed!r}")
            return
        previous = self._state.stamp if self._state is not None else 0.0
        try:
            if self.driver.state is LifecycleState.INACTIVE:
                # A driver that went inactive by itself (a tripped link) is armed again only by a
                # deliberate call like this one; its own checks refuse while the link is down.
                self.driver.activate()
                self.log.info("driver active again")
            if self.task is not None:
                info = dict(self.task.reset(seed))
            elif isinstance(self.driver, Resettable):
                self.driver.reset(seed)
                info = {}
            else:
                info = {}
        except Exception as error:  # a failed reset must reach the caller, not kill the node
            self.log.exception("reset failed")
            call.fail(f"reset failed: {error!r}")
            return
        # Stamps keep increasing across episodes, so that no old command matches a new state.
        raw_stamp = self.driver.read_state().stamp
        if raw_stamp + self._stamp_offset <= previous:
            self._stamp_offset = previous - raw_stamp + self.config.period
        self.episode += 1
        self.seed = seed
        self.steps = 0
        self._episode_over = False
        self._command = None
        self._invalid = None
        self._hold, self._hold_command, self._driver_holds = None, None, False
        self._early = [item for item in self._early if item.kind != "command"]
        self.watchdog.disarm()
        state = self._read_state()
        self._episode_stamp = state.stamp
        self._set_hold(HoldReason.NO_COMMAND, "episode started")
        reply = {"episode": self.episode, "seed": seed, "stamp": state.stamp, **info}
        # The event goes out before the first state and image, so that nodes reset before they see them.
        self.node.event("episode_start", **reply)
        if "target" in info:
            self._target_out.put(TargetPosition(np.asarray(info["target"], dtype=float), state.stamp))
        self._frames = None
        self._publish_state(republish=True)
        call.reply(reply)
        if self.config.clock is ClockMode.LOCKSTEP:
            self.watchdog.feed()

    def status(self) -> dict[str, Any]:
        """What the status service replies: mode, hold, episode, counters."""
        state = self._state
        return {
            "node": self.config.name,
            "clock": self.config.clock.value,
            "period": self.config.period,
            "watchdog": self.config.watchdog,
            "holding": self._hold is not None,
            "hold_reason": self._hold.value if self._hold is not None else None,
            "estop": self.estop.engaged,
            "episode": self.episode,
            "seed": self.seed,
            "steps": self.steps,
            "episode_over": self._episode_over,
            "task_drives": self._task_drives(),
            "commands": self.commands,
            "received": self.received,
            "control_ticks": self.control_ticks,
            "fresh_ticks": self.fresh_ticks,
            "overruns": self._overruns,
            "stamp": state.stamp if state is not None else None,
            "positions": state.positions.tolist() if state is not None else None,
            "drops": self.node.drops.snapshot(),
            "driver": self._driver_report,
        }

    def _driver_status(self) -> dict[str, Any]:
        """The driver's lifecycle state and its link's counters (``ArmDriver.diagnostics``).

        Read on the loop thread only (for each status call): ``status`` is also the node's info,
        answered on a Zenoh thread, where reading an RSI driver could undo the loop's activation.
        """
        try:
            return {"state": self.driver.state.value, **self.driver.diagnostics()}
        except DriverError as error:
            return {"state": self.driver.state.value, "error": str(error)}


def add_arm_arguments(parser: argparse.ArgumentParser) -> None:
    """The arm node's options (and the bus options) on ``parser``."""
    defaults = ArmNodeConfig()
    parser.add_argument("--name", default=defaults.name, help="node name seen by the tools")
    parser.add_argument(
        "--clock",
        choices=[mode.value for mode in ClockMode],
        default=defaults.clock.value,
        help="realtime: paced to the wall clock; lockstep: one step per command (reproducible)",
    )
    parser.add_argument(
        "--period",
        type=float,
        default=argparse.SUPPRESS,  # absent: the driver's step decides (arm_config_from_args)
        help=f"control period [s] (default: a simulator's own step, else {defaults.period})",
    )
    parser.add_argument(
        "--watchdog", type=float, default=defaults.watchdog, help="hold after this silence [s]"
    )
    parser.add_argument("--no-camera", action="store_true", help="do not publish camera images")
    parser.add_argument("--depth", action="store_true", help="also publish the depth image")
    add_run_arguments(parser)
    add_bus_arguments(parser)


def simulated_period(driver: object) -> float | None:
    """The simulated time of one ``step()`` of a simulator's driver [s]; None for any other driver."""
    period = getattr(driver, "control_period", None)
    return period if isinstance(period, float) else None


def arm_config_from_args(args: argparse.Namespace, driver: ArmDriver | None = None) -> ArmNodeConfig:
    """The ArmNodeConfig of arguments parsed by a parser set up with :func:`add_arm_arguments`.

    Without ``--period`` the period is ``driver.control_period`` when the driver has one (a
    simulator's step, so that real time keeps its time to the wall clock), else the default.
    """
    period = getattr(args, "period", None)
    if period is None:
        period = simulated_period(driver)
        if period is None:
            period = ArmNodeConfig.period
    return ArmNodeConfig(
        name=args.name,
        clock=ClockMode(args.clock),
        period=period,
        watchdog=args.watchdog,
        camera=not args.no_camera,
        depth=args.depth,
    )


def serve_arm(driver: ArmDriver, args: argparse.Namespace, task: EpisodeTask | None = None) -> None:
    """Run the arm node for parsed arguments until killed (or ``--duration``); for entry points."""
    configure_logging(args.log_level)
    stop_on_interrupt()
    with ArmNode(driver, arm_config_from_args(args, driver), bus_config_from_args(args), task=task) as arm:
        try:
            arm.run(duration=args.duration)
        except KeyboardInterrupt:
            arm.log.info("interrupted; holding and leaving the bus")


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m stack.bus.arm_node --driver NAME``: the arm node for any registered driver."""
    from stack.drivers.registry import DRIVERS, make_driver

    parser = argparse.ArgumentParser(
        prog="python -m stack.bus.arm_node",
        description="The node that owns the arm: executes joint commands, publishes joint states "
        "(and camera images), holds on watchdog, estop and invalid commands.",
    )
    parser.add_argument("--driver", default="sim", help=f"driver name, one of {sorted(DRIVERS)}")
    add_arm_arguments(parser)
    args = parser.parse_args(argv)
    serve_arm(make_driver(args.driver), args)


if __name__ == "__main__":
    cli.run(main)
