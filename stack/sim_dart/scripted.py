"""A scripted reach and grasp on the simulator: approach, descend, close, lift, hold.

It drives the arm through the driver interface only (``send`` and ``step``), with straight-line
TCP moves solved by the simulator's small IK, and judges the grasp from the simulator's ground
truth. It is the simulator's demonstration and test of its grasp physics, not a policy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.drivers.interface import JointCommand
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.reach import TcpIk, down_rotation


@dataclass(frozen=True)
class GraspConfig:
    """The scripted grasp's motions."""

    approach_height: float = 0.10
    """Height of the approach point above the object's centre [m]."""
    lift_height: float = 0.10
    """How far the object is lifted [m]."""
    speed: float = 0.3
    """TCP speed of the approach [m/s]."""
    slow_speed: float = 0.15
    """TCP speed of the descent and the lift [m/s]."""
    settle_time: float = 0.2
    """Pause after each move [s]."""
    close_time: float = 0.5
    """Time given to the fingers to close [s]."""
    hold_time: float = 1.0
    """Time the object is held up [s]."""
    grip: float = 0.0
    """Gripper command while grasping, 0 closed .. 1 open."""
    success_fraction: float = 0.9
    """A grasp succeeds when the object rose at least this fraction of ``lift_height`` and is held."""


@dataclass(frozen=True, eq=False)
class PhaseRecord:
    """The state at the end of one phase."""

    name: str
    """Phase name."""
    time: float
    """Simulated time at its end [s]."""
    tcp: NDArray[np.float64]
    """TCP position (3,) [m]."""
    object: NDArray[np.float64]
    """Object centre (3,) [m]."""
    held: bool
    """Whether the gripper held the object."""


@dataclass(frozen=True, eq=False)
class GraspReport:
    """What the scripted grasp achieved."""

    success: bool
    """The object was lifted and held to the end."""
    lift: float
    """Height the object rose from its start [m]."""
    phases: tuple[PhaseRecord, ...]
    """One record per phase, in order."""

    def summary(self) -> str:
        """A few lines for a terminal."""
        lines = [
            f"  {p.name:<9} t={p.time:5.2f} s  tcp={np.round(p.tcp, 3)}  object={np.round(p.object, 3)}  "
            f"held={p.held}"
            for p in self.phases
        ]
        verdict = "succeeded" if self.success else "FAILED"
        return "\n".join([*lines, f"grasp {verdict}: object lifted {self.lift * 100:.1f} cm"])


def scripted_grasp(
    driver: SimDriver,
    config: GraspConfig | None = None,
    ik: TcpIk | None = None,
    on_phase: Callable[[PhaseRecord], None] | None = None,
) -> GraspReport:
    """Grasp the object from wherever the episode placed it; the driver must be active.

    ``on_phase`` is called at the end of each phase (for example to render a frame).
    """
    config = config or GraspConfig()
    ik = ik or TcpIk()
    # The time one step() simulates: control_period rounded to whole physics steps, so that the
    # phases last their configured times whatever the physics step.
    period = driver.control_period
    start = driver.sim_state()
    centre = start.object_pose[:3, 3].copy()
    rotation = start.object_pose[:3, :3]
    # Fingers close along the flange y axis; square to the object's faces (yaw modulo 90 degrees).
    object_yaw = np.arctan2(rotation[1, 0], rotation[0, 0])
    home = start.tcp_pose[:3, :3]
    home_yaw = np.arctan2(home[1, 0], home[0, 0])
    # The square yaw nearest to the arm's own.
    yaw = home_yaw + (object_yaw - home_yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    orientation = down_rotation(yaw)
    q = start.positions.copy()
    tcp = start.tcp_pose[:3, 3].copy()
    phases: list[PhaseRecord] = []

    def hold(gripper: float, duration: float) -> None:
        for _ in range(round(duration / period)):
            driver.send(JointCommand(q, gripper))
            driver.step()

    def move(target: NDArray[np.float64], gripper: float, speed: float) -> None:
        nonlocal q, tcp
        steps = max(1, int(np.ceil(np.linalg.norm(target - tcp) / (speed * period))))
        for k in range(1, steps + 1):
            q = ik.solve(tcp + (target - tcp) * k / steps, orientation, q).positions
            driver.send(JointCommand(q, gripper))
            driver.step()
        tcp = target

    def record(name: str) -> None:
        state = driver.sim_state()
        phase = PhaseRecord(name, state.time, state.tcp_pose[:3, 3], state.object_pose[:3, 3], state.held)
        phases.append(phase)
        if on_phase is not None:
            on_phase(phase)

    above = centre + np.array([0.0, 0.0, config.approach_height])
    lifted = centre + np.array([0.0, 0.0, config.lift_height])
    move(above, 1.0, config.speed)
    hold(1.0, config.settle_time)
    record("approach")
    move(centre, 1.0, config.slow_speed)
    hold(1.0, config.settle_time)
    record("descend")
    hold(config.grip, config.close_time)
    record("close")
    move(lifted, config.grip, config.slow_speed)
    record("lift")
    hold(config.grip, config.hold_time)
    record("hold")
    lift = float(phases[-1].object[2] - centre[2])
    success = phases[-1].held and lift >= config.success_fraction * config.lift_height
    return GraspReport(success=success, lift=lift, phases=tuple(phases))
