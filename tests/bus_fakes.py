"""Stand-ins for the parts the bus tests are not about: an arm, a camera, a controller, a policy.

Also runnable as nodes in their own processes, for the multi-process tests:
``python tests/bus_fakes.py arm|ik|policy [--clock lockstep] --listen ... --connect ...``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stack.bus.arm_node import ArmNode, add_arm_arguments, arm_config_from_args
from stack.bus.ik_node import IkNode, IkNodeConfig
from stack.bus.messages import CameraImage, CartesianCommand
from stack.bus.node import configure_logging
from stack.bus.policy_node import PolicyNode, PolicyNodeConfig
from stack.bus.session import add_bus_arguments, bus_config_from_args
from stack.drivers.interface import ArmDriver, JointCommand, JointState

HOME = np.array([0.0, -0.5, 1.0, 0.0, 0.8, 0.0])
GOAL = np.array([0.4, -0.2, 0.7, 0.1, 0.6, 0.0])
SIDE = 16


@dataclass
class FakeArm(ArmDriver):
    """A kinematic arm: each step moves every joint a fixed fraction of the way to its set-point."""

    period: float = 0.05
    """Simulated time per step [s]."""
    gain: float = 0.5
    """Fraction of the remaining distance covered per step."""
    q: NDArray[np.float64] = field(default_factory=lambda: HOME.copy())
    setpoint: NDArray[np.float64] = field(default_factory=lambda: HOME.copy())
    gripper: float = 1.0
    time: float = 0.0
    writes: int = 0

    def _connect(self) -> None:
        self.setpoint = self.q.copy()

    def _disconnect(self) -> None:
        pass

    def read_state(self) -> JointState:
        return JointState(self.q.copy(), np.zeros(6), self.gripper, self.time)

    def _write(self, command: JointCommand) -> None:
        self.setpoint = np.asarray(command.positions, dtype=float).copy()
        self.gripper = command.gripper
        self.writes += 1

    def step(self) -> None:
        self.q = self.q + self.gain * (self.setpoint - self.q)
        self.time += self.period

    def reset(self, seed: int | None = None) -> None:
        rng = np.random.default_rng(seed)
        self.q = HOME + rng.uniform(-0.1, 0.1, 6)
        self.setpoint = self.q.copy()
        self.time = 0.0


@dataclass
class FakeCameraArm(FakeArm):
    """A FakeArm with a camera whose picture is a deterministic function of the joints."""

    def render(self) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        return picture(self.q)


def picture(q: NDArray[np.float64]) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """rgb (16, 16, 3) whose rows encode the joints, and a depth (16, 16) [m]."""
    levels = np.clip((q + np.pi) / (2 * np.pi) * 255, 0, 255)
    rgb = np.zeros((SIDE, SIDE, 3), np.uint8)
    for joint in range(6):
        rgb[joint * 2 : joint * 2 + 2, :, joint % 3] = levels[joint]
    depth = np.full((SIDE, SIDE), 1.0 + float(q[0]) * 0.1, np.float32)
    return rgb, depth


def policy(image: CameraImage, depth: CameraImage | None = None) -> NDArray[np.float64]:
    """A Cartesian step read off the picture: drives the first three joints toward GOAL."""
    levels = np.array([image.data[j * 2, 0, j % 3] for j in range(6)], dtype=float)
    q = levels / 255 * 2 * np.pi - np.pi
    return np.clip(0.5 * (GOAL[:3] - q[:3]), -0.05, 0.05)


def controller(state: JointState, command: CartesianCommand) -> NDArray[np.float64]:
    """q* = q + (delta, 0, 0, 0): the Cartesian step applied to the first three joints."""
    return state.positions + np.concatenate((command.delta, np.zeros(3)))


@dataclass
class FakeTask:
    """An episode: it ends after ``max_steps`` steps or when the first three joints are at GOAL."""

    arm: FakeArm
    max_steps: int = 30
    tolerance: float = 0.02
    steps: int = 0

    def reset(self, seed: int | None) -> dict[str, Any]:
        self.arm.reset(seed)
        self.steps = 0
        return {"target": [0.5, 0.0, 0.1]}

    def after_step(self, state: JointState) -> dict[str, Any] | None:
        self.steps += 1
        error = float(np.max(np.abs(state.positions[:3] - GOAL[:3])))
        if error < self.tolerance or self.steps >= self.max_steps:
            return {"success": error < self.tolerance, "error": error, "q": state.positions.tolist()}
        return None


def episode_in_one_process(seed: int, max_steps: int = 30) -> dict[str, Any]:
    """The same episode as the bus runs, without the bus: the reference of the lockstep tests."""
    from stack.bus.cdr import canonical_stamp

    arm = FakeCameraArm()
    task = FakeTask(arm, max_steps=max_steps)
    arm.connect()
    arm.activate()
    task.reset(seed)
    while True:
        state = arm.read_state()
        image = CameraImage(picture(arm.q)[0], canonical_stamp(state.stamp))
        delta = policy(image)
        arm.send(JointCommand(controller(state, CartesianCommand(delta, image.stamp)), 1.0))
        arm.step()
        info = task.after_step(arm.read_state())
        if info is not None:
            return info | {"steps": task.steps}


def main() -> None:
    parser = argparse.ArgumentParser(description="fake nodes for the bus tests")
    parser.add_argument("role", choices=["arm", "ik", "policy"])
    parser.add_argument("--max-steps", type=int, default=30)
    parser.add_argument("--no-task", action="store_true", help="arm without episodes (runs until killed)")
    known, rest = parser.parse_known_args()
    configure_logging("INFO")
    if known.role == "arm":
        sub = argparse.ArgumentParser()
        add_arm_arguments(sub)
        args = sub.parse_args(rest)
        arm = FakeCameraArm()
        task = None if known.no_task else FakeTask(arm, known.max_steps)
        with ArmNode(arm, arm_config_from_args(args), bus_config_from_args(args), task=task) as node:
            node.run(duration=args.duration)
        return
    sub = argparse.ArgumentParser()
    sub.add_argument("--duration", type=float, default=60.0)
    add_bus_arguments(sub)
    args = sub.parse_args(rest)
    bus = bus_config_from_args(args)
    worker = (
        IkNode(controller, IkNodeConfig(), bus)
        if known.role == "ik"
        else PolicyNode(policy, PolicyNodeConfig(), bus)
    )
    with worker:
        worker.run(duration=args.duration)


if __name__ == "__main__":
    main()
