"""One small interface for the arm, whether simulated or real.

Modelled on LeRobot's ``Robot`` (connect / disconnect, observation, ``send_action`` returning what
was actually sent) and ros2_control's lifecycle (commands only while active).
"""

from __future__ import annotations

import abc
import enum
import math
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

import numpy as np
from numpy.typing import NDArray

from stack.robot.dh import JOINT_LIMITS, JOINT_NAMES


class DriverError(Exception):
    """Root error of the drivers; the message says what went wrong and how to fix it."""


class LifecycleError(DriverError):
    """A call that the driver's lifecycle state does not allow (for example a command while inactive)."""


class LifecycleState(enum.Enum):
    """ros2_control's lifecycle: configured (connected, holding), active (accepts commands), inactive."""

    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    ACTIVE = "active"
    INACTIVE = "inactive"


@dataclass(frozen=True)
class JointState:
    """What the arm reports."""

    positions: NDArray[np.float64]
    """Arm joint positions q, shape (6,) [rad]."""
    velocities: NDArray[np.float64]
    """Arm joint velocities, shape (6,) [rad/s]."""
    gripper: float
    """Gripper opening, 0 closed .. 1 fully open."""
    stamp: float
    """Time of the reading on the driver's clock [s]."""
    names: tuple[str, ...] = JOINT_NAMES


@dataclass(frozen=True)
class JointCommand:
    """A position set-point for the arm and the gripper."""

    positions: NDArray[np.float64]
    """Arm joint set-points q*, shape (6,) [rad]."""
    gripper: float = 1.0
    """Gripper set-point, 0 closed .. 1 fully open."""


@dataclass
class ArmDriver(abc.ABC):
    """Base of every arm driver: the lifecycle and the limit clipping live here.

    A subclass implements four methods: ``_connect``, ``_disconnect``, ``read_state`` and
    ``_write``. Commands pass through ``send`` only, which refuses them unless the driver is
    active and clips them to the joint ranges first. A driver whose hardware must be told when
    commands start and stop also overrides ``_on_activate`` / ``_on_deactivate``, and one that
    keeps counters of its link reports them through ``diagnostics``; one whose set-point leads the
    measured position holds it by itself in ``hold``.
    """

    lower: NDArray[np.float64] = field(default_factory=lambda: -JOINT_LIMITS.copy(), kw_only=True)
    """Lower joint position limits, shape (6,) [rad]."""
    upper: NDArray[np.float64] = field(default_factory=lambda: JOINT_LIMITS.copy(), kw_only=True)
    """Upper joint position limits, shape (6,) [rad]."""
    state: LifecycleState = field(default=LifecycleState.UNCONFIGURED, init=False)

    @abc.abstractmethod
    def _connect(self) -> None:
        """Open the connection to the arm; it must hold still afterwards."""

    @abc.abstractmethod
    def _disconnect(self) -> None:
        """Close the connection; the arm holds."""

    @abc.abstractmethod
    def read_state(self) -> JointState:
        """The latest joint state."""

    @abc.abstractmethod
    def _write(self, command: JointCommand) -> None:
        """Pass an already-clipped command to the arm."""

    def _on_activate(self) -> None:
        """Prepare the arm to follow commands; raise ``LifecycleError`` to refuse. No-op by default."""
        return None

    def _on_deactivate(self) -> None:
        """Make the arm hold its last set-point. No-op by default."""
        return None

    def diagnostics(self) -> dict[str, int | float | str | bool]:
        """Counters and health of the link to the arm, for status reports; empty by default."""
        return {}

    def hold(self) -> NDArray[np.float64] | None:
        """Hold the arm by itself where it is heading now, until the next command; returns where [rad].

        For a driver whose set-point leads the measured position (RSI's correction, a controller's
        own interpolation): held at the measured position, such an arm would be sent back to where
        it was a moment ago. None (the default): the caller holds the arm by sending the measured
        positions as the set-point.
        """
        return None

    def connect(self) -> None:
        """Connect; the driver is then configured and holds until activated."""
        if self.state is LifecycleState.UNCONFIGURED:
            self._connect()
            self.state = LifecycleState.CONFIGURED

    def disconnect(self) -> None:
        """Disconnect from any state."""
        if self.state is not LifecycleState.UNCONFIGURED:
            self._disconnect()
            self.state = LifecycleState.UNCONFIGURED

    def activate(self) -> None:
        """Allow commands."""
        if self.state is LifecycleState.UNCONFIGURED:
            raise LifecycleError("connect the driver before activating it")
        if self.state is LifecycleState.ACTIVE:
            return
        self._on_activate()
        self.state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """Refuse commands; the arm holds its last set-point."""
        if self.state is LifecycleState.ACTIVE:
            self._on_deactivate()
            self.state = LifecycleState.INACTIVE

    def clip(self, command: JointCommand) -> JointCommand:
        """The command limited to the joint ranges and the gripper to [0, 1].

        Raises:
            DriverError: for a wrong shape or a non-finite value, which no clipping can repair.

        """
        try:
            positions = np.asarray(command.positions, dtype=float)
        except (TypeError, ValueError):
            raise DriverError(f"joint command {command.positions!r} is not an array of numbers") from None
        if positions.shape != self.lower.shape:
            raise DriverError(f"joint command has shape {positions.shape}, expected {self.lower.shape}")
        try:
            gripper = float(command.gripper)
        except (TypeError, ValueError):
            raise DriverError(f"gripper set-point {command.gripper!r} is not a number in [0, 1]") from None
        # Runs for every command: plain min/max and one isfinite pass, a third of np.clip's time.
        if not (math.isfinite(gripper) and np.isfinite(positions).all()):
            raise DriverError("joint command contains NaN or infinity; send finite set-points")
        clipped = np.minimum(np.maximum(positions, self.lower), self.upper)
        return JointCommand(clipped, min(max(gripper, 0.0), 1.0))

    def send(self, command: JointCommand) -> JointCommand:
        """Send a command and return the one actually sent, after clipping to the limits.

        Raises:
            LifecycleError: unless the driver is active.
            DriverError: for a malformed command.

        """
        if self.state is not LifecycleState.ACTIVE:
            raise LifecycleError(f"driver is {self.state.value}; activate it before sending commands")
        sent = self.clip(command)
        self._write(sent)
        return sent

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.disconnect()
