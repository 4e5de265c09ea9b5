"""The IK controller node: Cartesian command and joint state in, joint command out.

The node pairs each Cartesian command with the joint state it answers: the command's stamp is the
stamp of the camera image it was computed from, which the arm node published together with a
joint state of the same stamp. So the IK sees exactly the state the policy saw, in lockstep and in
real time alike, and a lockstep episode over the bus is the same as in one process.

The controller itself is a plain function, ``(state, command) -> joint set-points (6,) [rad]``:
:class:`IkQpController` wraps ``stack.ik_qp`` (imported only when used); the entry point may pass
any other, such as the task environment's own action-to-joint map.
"""

from __future__ import annotations

import argparse
import math
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.bus.exceptions import MessageError, Problem
from stack.bus.messages import (
    CARTESIAN,
    GRIPPER,
    JOINT_COMMAND,
    JOINT_STATE,
    CartesianCommand,
    StampedJointCommand,
)
from stack.bus.node import HelpFormatter, Node, Received
from stack.bus.session import BusConfig
from stack.bus.worker import WorkerNode
from stack.drivers.interface import JointState

if TYPE_CHECKING:
    from stack.ik_qp import IkConfig

Controller = Callable[[JointState, CartesianCommand], NDArray[np.float64]]
"""(joint state, Cartesian command) -> arm joint set-points q* (6,) [rad]."""


@dataclass(frozen=True)
class IkNodeConfig:
    """Options of the IK controller node."""

    name: str = "ik"
    """Node name (liveliness token)."""
    match_stamp: bool = True
    """Answer each command from the joint state of the same stamp (else from the newest state)."""
    match_timeout: float = 0.2
    """How long to wait for the joint state of a command's stamp [s]."""
    gripper: float = 1.0
    """Gripper set-point until a ``cmd/gripper`` sample says otherwise, 0 closed .. 1 open."""
    history: int = 64
    """Joint states kept for pairing."""


class IkQpController:
    """The project's QP differential IK as a controller: q* = q + dq(q, delta)."""

    def __init__(self, config: IkConfig | None = None) -> None:
        from stack.ik_qp import IkConfig, IkSolver

        self.solver = IkSolver(config if config is not None else IkConfig())
        self.last_status = ""
        """Status of the last solve."""

    def __call__(self, state: JointState, command: CartesianCommand) -> NDArray[np.float64]:
        result = self.solver.solve(state.positions, command.delta)
        self.last_status = result.status.value
        return np.asarray(state.positions + result.dq, dtype=np.float64)


class IkNode(WorkerNode[CartesianCommand]):
    """Turns the policy's Cartesian commands into joint commands for the arm node."""

    def __init__(
        self, controller: Controller, config: IkNodeConfig | None = None, bus: BusConfig | None = None
    ) -> None:
        self.config = config if config is not None else IkNodeConfig()
        super().__init__(Node(self.config.name, bus))
        self.controller = controller
        keys = self.node.keys
        self._states: OrderedDict[float, JointState] = OrderedDict()
        self._latest: JointState | None = None
        self._condition = threading.Condition()
        self.gripper = self.config.gripper
        self._out = self.node.publisher(keys.cmd_joint, JOINT_COMMAND)
        self.node.subscribe(keys.joint_states, JOINT_STATE, self._on_state)
        self.node.subscribe(keys.cmd_cartesian, CARTESIAN, lambda s: self.inbox.put(s.value))
        self.node.subscribe(keys.cmd_gripper, GRIPPER, self._on_gripper)

    def _on_state(self, sample: Received[JointState]) -> None:
        with self._condition:
            self._states[sample.value.stamp] = sample.value
            while len(self._states) > self.config.history:
                self._states.popitem(last=False)
            self._latest = sample.value
            self._condition.notify_all()

    def _on_gripper(self, sample: Received[float]) -> None:
        self.gripper = sample.value

    def state_for(self, stamp: float, timeout: float) -> JointState | None:
        """The joint state of ``stamp`` (waiting up to ``timeout`` [s]), or None."""
        with self._condition:
            self._condition.wait_for(lambda: stamp in self._states, timeout)
            return self._states.get(stamp)

    def process(self, item: CartesianCommand) -> None:
        if self.config.match_stamp:
            state = self.state_for(item.stamp, self.config.match_timeout)
        else:
            state = self._latest
        if state is None:
            self.node.drops.drop(
                self.node.keys.cmd_cartesian,
                MessageError(Problem.STALE, f"no joint state of stamp {item.stamp} s to answer from"),
            )
            return
        setpoints = np.asarray(self.controller(state, item), dtype=np.float64)
        if setpoints.shape != (6,) or not all(map(math.isfinite, setpoints.tolist())):
            self.log.error("controller returned %s for %s; no command sent", setpoints, item.delta)
            return
        self._out.put(StampedJointCommand(positions=setpoints, gripper=self.gripper, stamp=state.stamp))


def ik_arguments(config: IkConfig) -> list[str]:
    """The node's options that make it solve as ``config`` does (its dt, max_step and backend)."""
    return ["--dt", repr(config.dt), "--max-step", repr(config.max_step), "--backend", config.backend]


def ik_config_from_args(args: argparse.Namespace) -> IkConfig:
    """The IK configuration of parsed options (the others at ``IkConfig``'s defaults)."""
    from stack.ik_qp import IkConfig

    return IkConfig(dt=args.dt, max_step=args.max_step, backend=args.backend)


def parser() -> argparse.ArgumentParser:
    """The node's command line."""
    from stack.bus.node import add_run_arguments
    from stack.bus.session import add_bus_arguments
    from stack.ik_qp import IkConfig

    defaults = IkConfig()
    parser = argparse.ArgumentParser(
        prog="python -m stack.bus.ik_node",
        description="The IK controller node: each Cartesian command, with the joint state it answers, "
        "becomes a joint command within the joint ranges (stack.ik_qp).",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--dt", type=float, default=defaults.dt, help="control period [s]")
    parser.add_argument("--max-step", type=float, default=defaults.max_step, help="longest TCP step [m]")
    parser.add_argument("--backend", default=defaults.backend, help="QP backend (osqp, daqp, proxqp, ...)")
    parser.add_argument(
        "--latest-state",
        action="store_true",
        help="answer from the newest joint state instead of the one of the command's stamp "
        "(for a camera that is not stamped by the arm)",
    )
    parser.add_argument("--name", default="ik", help="node name seen by the tools")
    add_run_arguments(parser)
    add_bus_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> None:
    """``python -m stack.bus.ik_node``: the QP IK between the policy and the arm."""
    from stack.bus.node import configure_logging, stop_on_interrupt
    from stack.bus.session import bus_config_from_args
    from stack.ik_qp import InvalidConfig, UnknownBackend

    command_line = parser()
    args = command_line.parse_args(argv)
    try:
        controller = IkQpController(ik_config_from_args(args))
    except (InvalidConfig, UnknownBackend) as error:  # a bad option value, as argparse's own
        command_line.error(str(error))
    configure_logging(args.log_level)
    stop_on_interrupt()
    config = IkNodeConfig(name=args.name, match_stamp=not args.latest_state)
    IkNode(controller, config, bus_config_from_args(args)).serve(args.duration)


if __name__ == "__main__":
    cli.run(main)
