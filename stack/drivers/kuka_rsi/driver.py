"""``RsiDriver``: a KUKA KR arm through the Robot Sensor Interface (Ethernet RSI, XML over UDP).

The controller runs an RSI program with an axis correction object in absolute mode (the
corrections ``AK`` are relative to the set-point when RSI started) and sends a ``<Rob>`` packet
every cycle. The answering process (``answer_loop``) answers each one from the latest set-point
it holds; this driver only updates that set-point and reads the latest state, so the bus and the
controller's cycle never wait for each other.

Lifecycle on RSI:

- ``connect``: listen, start the answering process, wait for the first ``<Rob>`` packet; the
  answers then carry zero correction in a new RSI session, or the correction the controller holds
  in the one the driver answered before, so the arm holds where it is (configured).
- ``activate``: the answers move toward the set-point, by at most ``max_step_deg`` per cycle and
  inside the joint ranges; the set-point starts at the position held (active). Refused while an
  axis is held outside its range: following would drive it to the limit with no command.
- ``deactivate``, or ``miss_limit`` consecutive cycles without an answer: the answers keep the
  last correction, so the arm holds (inactive); ``activate`` resumes once packets flow again.
- ``disconnect``: stop answering; the controller then counts late answers and ends RSI itself.

The gripper is not driven over RSI (its I/O is wired to the controller's outputs and left to a
separate driver); the commanded gripper value is kept and reported in the state unchanged.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from stack.drivers.interface import ArmDriver, JointCommand, JointState, LifecycleError, LifecycleState
from stack.drivers.kuka_rsi.answer_loop import AnswerLoop, LoopSnapshot, Session, correction_range
from stack.drivers.kuka_rsi.config import RsiConfig
from stack.drivers.kuka_rsi.exceptions import RsiError
from stack.drivers.kuka_rsi.protocol import AXES, DECIMALS


@dataclass
class RsiDriver(ArmDriver):
    """The arm behind a KUKA controller's RSI; the joint ranges come from ``config``."""

    config: RsiConfig = field(default_factory=RsiConfig)
    """Where to listen, the controller's cycle, the limits."""
    _loop: AnswerLoop | None = field(default=None, init=False, repr=False)
    _session: Session | None = field(default=None, init=False, repr=False)
    """The RSI session the last loop answered: the controller's correction is relative to its reference."""
    _gripper: float = field(default=1.0, init=False, repr=False)

    def __post_init__(self) -> None:
        self.lower = np.asarray(self.config.joint_lower, dtype=float)
        self.upper = np.asarray(self.config.joint_upper, dtype=float)

    @property
    def address(self) -> tuple[str, int] | None:
        """The ``(host, port)`` the driver receives ``<Rob>`` packets on while connected."""
        return None if self._loop is None else self._loop.address

    def _connect(self) -> None:
        # Seeded with the last loop's session: zero correction, sent to a controller that still runs
        # it, would jump the arm back to where that session started.
        loop = AnswerLoop(self.config, self._session)
        host, port = loop.start()
        deadline = time.monotonic() + self.config.connect_timeout
        while not loop.snapshot().has_packet:
            if not loop.alive:
                loop.stop()
                raise RsiError("the RSI answering process ended while connecting; see its log above")
            if time.monotonic() > deadline:
                loop.stop()
                raise RsiError(
                    f"no <Rob> packet arrived on {host}:{port} within {self.config.connect_timeout} s; "
                    "start the RSI program on the controller (RSI_ON) and check that IP_NUMBER and PORT "
                    "in its RSI ETHERNET configuration name this address"
                )
            time.sleep(0.002)
        self._loop = loop

    def _disconnect(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._session = self._loop.last_session() or self._session
            self._loop = None

    def _connected_loop(self) -> AnswerLoop:
        if self._loop is None:
            raise RsiError("the RSI driver is not connected; call connect() first")
        return self._loop

    def snapshot(self) -> LoopSnapshot:
        """The answering loop's latest state and counters.

        Raises:
            RsiError: when not connected, or when the answering process has ended.

        """
        loop = self._connected_loop()
        if not loop.alive:
            if self.state is LifecycleState.ACTIVE:
                self.state = LifecycleState.INACTIVE
            raise RsiError("the RSI answering process has ended; disconnect and connect again")
        snapshot = loop.snapshot()
        if snapshot.tripped and self.state is LifecycleState.ACTIVE:
            self.state = LifecycleState.INACTIVE
        return snapshot

    def read_state(self) -> JointState:
        """The axis positions of the latest ``<Rob>`` packet (``AIPos``) [rad] and their rate [rad/s]."""
        snapshot = self.snapshot()
        return JointState(
            positions=np.deg2rad(snapshot.aipos),
            velocities=np.deg2rad(snapshot.velocity),
            gripper=self._gripper,
            stamp=snapshot.arrival,
        )

    def _write(self, command: JointCommand) -> None:
        snapshot = self.snapshot()
        if snapshot.tripped:
            raise LifecycleError(
                f"the RSI link missed {self.config.miss_limit} consecutive cycles, so the driver went "
                "inactive and holds; activate it again once the controller's packets flow"
            )
        self._connected_loop().set_setpoint(np.rad2deg(command.positions))
        self._gripper = command.gripper

    def _on_activate(self) -> None:
        snapshot = self.snapshot()
        silent = time.time() - snapshot.arrival
        if silent > self.config.miss_limit * self.config.cycle_time:
            raise LifecycleError(
                f"no <Rob> packet for {silent:.2f} s, so the RSI link is down; restart the RSI program "
                "on the controller, then disconnect and connect the driver"
            )
        self._check_inside_ranges(snapshot)
        self._connected_loop().set_follow(True, snapshot.commanded)

    def _check_inside_ranges(self, snapshot: LoopSnapshot) -> None:
        """Refuse to follow from a held position outside the joint ranges.

        The answers never lead outside the ranges, so following would drive such an axis to its
        limit at once, with no command sent.
        """
        low, high = correction_range(snapshot.reference, np.rad2deg(self.lower), np.rad2deg(self.upper))
        # Both sides lie on the packets' grid, up to floating-point error: half a grid step apart
        # tells an axis at its limit, where the answers leave it, from one beyond.
        half = 0.5 * 10.0**-DECIMALS
        outside = [
            f"{AXES[axis]} at {snapshot.commanded[axis]:.4f} deg is outside its range "
            f"{np.rad2deg(self.lower[axis]):.4f}..{np.rad2deg(self.upper[axis]):.4f} deg"
            for axis in range(6)
            if not low[axis] - half <= snapshot.correction[axis] <= high[axis] + half
        ]
        if outside:
            it, its = ("it", "its range") if len(outside) == 1 else ("them", "their ranges")
            raise LifecycleError(
                f"cannot activate: {'; '.join(outside)}, and following would drive {it} to the limit "
                f"with no command sent; jog {it} inside {its} on the teach pendant first (with the RSI "
                "program stopped), then start RSI again and activate"
            )

    def hold(self) -> NDArray[np.float64]:
        """Hold where the answers command the arm, ``reference + correction``; returns it [rad].

        That leads ``AIPos`` while the arm moves: held there it stops where it is heading, where a
        hold at the measured position would turn it back by the lag. The answering loop takes the
        point itself, between two answers, so that no step already sent is undone.
        """
        loop = self._connected_loop()
        loop.hold()
        return np.deg2rad(self.snapshot().commanded)

    def _on_deactivate(self) -> None:
        if self._loop is not None:
            self._loop.set_follow(False, self._loop.snapshot().commanded)

    def diagnostics(self) -> dict[str, int | float | str | bool]:
        """The link's counters (see ``RsiCounters``) and health."""
        snapshot = self.snapshot()
        report: dict[str, int | float | str | bool] = dict(asdict(snapshot.counters))
        report.update(
            tripped=snapshot.tripped,
            following=snapshot.following,
            consecutive_missed=snapshot.consecutive_missed,
            controller_delay=snapshot.controller_delay,
            ipoc=snapshot.ipoc,
            silent_s=time.time() - snapshot.arrival,
        )
        return report

    def latencies(self) -> NDArray[np.float64]:
        """The latest answer latencies (packet arrival to answer sent), oldest first, shape (n,) [s]."""
        return self._connected_loop().latencies()
