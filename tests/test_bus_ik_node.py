"""The IK node: pairs each Cartesian command with the joint state of its stamp, through stack.ik_qp."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from bus_fakes import HOME, FakeArm
from bus_helpers import (
    assert_a_stop_before_the_run_ends_it,
    hub_and_peer,
    running,
    wait_for_subscriber,
    wait_until,
)

from stack.bus import ik_node
from stack.bus.arm_node import ArmNode, ArmNodeConfig, ClockMode
from stack.bus.exceptions import Problem
from stack.bus.ik_node import IkNode, IkNodeConfig, IkQpController
from stack.bus.messages import (
    CARTESIAN,
    GRIPPER,
    JOINT_COMMAND,
    JOINT_STATE,
    CartesianCommand,
    StampedJointCommand,
)
from stack.bus.node import Node, Received
from stack.drivers.interface import JointState
from stack.ik_qp import IkConfig, Kinematics


@contextmanager
def ik_and_client(controller: Any, config: IkNodeConfig | None = None) -> Iterator[tuple[IkNode, Node]]:
    hub, peer = hub_and_peer()
    ik = IkNode(controller, config, hub)
    client = Node("client", peer)
    with running(ik, client):
        yield ik, client


def shift(state: JointState, command: CartesianCommand) -> np.ndarray:
    return state.positions + np.concatenate((command.delta, np.zeros(3)))


def test_commands_answer_the_state_of_their_stamp_with_the_latest_gripper() -> None:
    with ik_and_client(shift) as (ik, client):
        commands: list[StampedJointCommand] = []
        client.subscribe(client.keys.cmd_joint, JOINT_COMMAND, lambda s: commands.append(s.value))
        states = client.publisher(client.keys.joint_states, JOINT_STATE)
        cartesian = client.publisher(client.keys.cmd_cartesian, CARTESIAN)
        for key in (client.keys.joint_states, client.keys.cmd_cartesian, client.keys.cmd_gripper):
            assert wait_for_subscriber(client.session, key)
        assert wait_for_subscriber(ik.node.session, client.keys.cmd_joint)
        for stamp in (1.0, 2.0, 3.0):
            states.put(JointState(HOME + stamp / 10, np.zeros(6), 1.0, stamp))
        assert wait_until(lambda: ik.state_for(3.0, 0.0) is not None)
        client.publisher(client.keys.cmd_gripper, GRIPPER).put(0.25)
        assert wait_until(lambda: ik.gripper == 0.25)
        cartesian.put(CartesianCommand(np.array([0.01, 0.0, 0.0]), 2.0))  # the state of 2 s, not the newest
        assert wait_until(lambda: commands)
        np.testing.assert_allclose(commands[0].positions, HOME + 0.2 + [0.01, 0, 0, 0, 0, 0])
        assert commands[0].stamp == 2.0 and commands[0].gripper == 0.25
        cartesian.put(CartesianCommand(np.array([0.01, 0.0, 0.0]), 7.0))  # no such state
        assert wait_until(lambda: ik.node.drops.count(client.keys.cmd_cartesian, Problem.STALE) == 1)
        assert len(commands) == 1


def test_a_controller_that_returns_nan_sends_nothing() -> None:
    with ik_and_client(lambda state, command: np.full(6, np.nan), IkNodeConfig(match_stamp=False)) as (
        ik,
        client,
    ):
        # Raw samples, undecoded: a NaN command would be dropped by a validating subscriber.
        sent: list[bytes] = []
        client.session.declare_subscriber(client.keys.cmd_joint, lambda s: sent.append(s.payload.to_bytes()))
        assert wait_for_subscriber(ik.node.session, client.keys.cmd_joint)
        assert wait_for_subscriber(client.session, client.keys.cmd_cartesian)
        assert wait_for_subscriber(client.session, client.keys.joint_states)
        client.publisher(client.keys.joint_states, JOINT_STATE).put(JointState(HOME, np.zeros(6), 1.0, 1.0))
        assert wait_until(lambda: ik._latest is not None)
        client.publisher(client.keys.cmd_cartesian, CARTESIAN).put(CartesianCommand(np.zeros(3), 1.0))
        assert wait_until(lambda: ik.processed == 1)
        time.sleep(0.3)  # what it sent would be on its way
        assert sent == []


@pytest.fixture(scope="module")
def start_q() -> np.ndarray:
    """A joint state with the gripper down above the table (the IK's own reach from HOME)."""
    from stack.ik_qp import IkSolver

    reach = IkSolver(IkConfig()).reach(HOME, [0.6, 0.0, 0.3])
    assert reach.converged
    return reach.q


def test_the_qp_ik_over_the_bus_drives_the_tcp_to_a_target(start_q: np.ndarray) -> None:
    target = np.array([0.7, 0.1, 0.2])
    hub, peer = hub_and_peer()
    arm = ArmNode(
        FakeArm(q=start_q.copy(), gain=1.0), ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=0.3), hub
    )
    ik = IkNode(IkQpController(IkConfig(dt=0.05, max_step=0.03)), bus=peer)
    client = Node("client", peer)
    kinematics = Kinematics(IkConfig().urdf, "tcp", IkConfig().arm_joints)
    errors: list[float] = []
    out = client.publisher(client.keys.cmd_cartesian, CARTESIAN)

    def on_state(sample: Received[JointState]) -> None:  # a scripted policy that sees the true TCP
        kinematics.update(sample.value.positions)
        error = target - kinematics.position
        errors.append(float(np.linalg.norm(error)))
        out.put(CartesianCommand(error, sample.value.stamp))

    threads = [threading.Thread(target=n.run, kwargs={"duration": 60.0}) for n in (arm, ik)]
    try:
        client.subscribe(client.keys.joint_states, JOINT_STATE, on_state)
        for thread in threads:
            thread.start()
        assert wait_until(lambda: len(errors) > 5 and errors[-1] < 1e-3, timeout=40), errors[-5:]
        assert errors[0] > 0.1
    finally:
        arm.stop()
        ik.stop()
        for thread in threads:
            thread.join(10)
        arm.close()
        ik.close()
        client.close()


def test_a_stop_before_the_run_ends_it_at_once() -> None:
    hub, _ = hub_and_peer()
    with IkNode(IkQpController(IkConfig()), bus=hub) as ik:
        assert_a_stop_before_the_run_ends_it(ik)


def test_a_bad_option_value_is_a_usage_error(capsys) -> None:
    for bad, says in (
        (["--dt", "0"], "IkConfig.dt"),
        (["--max-step", "nan"], "IkConfig.max_step"),
        (["--backend", "bogus"], "unknown IK backend 'bogus'"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            ik_node.main(bad)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert f"error: {says}" in err and "Traceback" not in err
