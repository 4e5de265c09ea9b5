"""Over the bus: the IK controller node and a scripted policy drive the RSI arm node to a target.

Three real processes beside this one (the controller emulator and ``python -m stack.drivers.kuka_rsi``
on loopback UDP and Zenoh); the IK node and the policy run here, unchanged from the simulator's
loop. Free ports, multicast scouting off, every wait bounded.
"""

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bus_helpers import hub_and_peer, running
from bus_helpers import wait_until as bus_wait_until
from test_kuka_rsi_driver import ROOT, driver_for, emulator, free_udp_port

from stack.bus.arm_node import ArmNode, ArmNodeConfig
from stack.bus.ik_node import IkNode, IkNodeConfig, IkQpController
from stack.bus.messages import (
    CARTESIAN,
    ESTOP,
    JOINT_COMMAND,
    JOINT_STATE,
    CartesianCommand,
    StampedJointCommand,
)
from stack.bus.node import Node, Received
from stack.bus.session import BusConfig
from stack.drivers import JointState
from stack.ik_qp import IkConfig, IkSolver, Kinematics

TARGET = np.array([0.45, 0.15, 0.15])
"""TCP target inside the workspace box [m]."""


def free_tcp_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class ScriptedPolicy:
    """Answers each joint state with a Cartesian step toward ``TARGET``, stamped with the state's stamp."""

    def __init__(self, node: Node) -> None:
        self.kinematics = Kinematics()
        self.lock = threading.Lock()
        self.distance = math.inf
        self.states = 0
        self.out = node.publisher(node.keys.cmd_cartesian, CARTESIAN)
        node.subscribe(node.keys.joint_states, JOINT_STATE, self.on_state)

    def on_state(self, sample: Received[JointState]) -> None:
        with self.lock:
            self.kinematics.update(sample.value.positions)
            error = TARGET - self.kinematics.position
            self.distance = float(np.linalg.norm(error))
            self.states += 1
        step = error * min(1.0, 0.03 / max(self.distance, 1e-9))
        self.out.put(CartesianCommand(delta=step, stamp=sample.value.stamp))


def test_ik_and_policy_drive_the_rsi_arm_over_the_bus(tmp_path: Path) -> None:
    home = IkSolver(IkConfig()).reach(np.zeros(6), [0.6, 0.0, 0.3])
    assert home.converged
    udp, zenoh_port = free_udp_port(), free_tcp_port()
    arm_endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    with emulator(udp, tmp_path, cycles=20_000, start=np.rad2deg(home.q), max_late=50) as run:
        args = [sys.executable, "-m", "stack.drivers.kuka_rsi", "--rsi", f"127.0.0.1:{udp}"]
        args += ["--listen", arm_endpoint, "--no-camera", "--duration", "60", "--connect-timeout", "20"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        arm = subprocess.Popen(args, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
        bus = BusConfig(connect=(arm_endpoint,))
        ik = IkNode(IkQpController(IkConfig(dt=0.05)), IkNodeConfig(match_stamp=True), bus)
        worker = threading.Thread(target=ik.run, kwargs={"duration": 60.0}, daemon=True)
        worker.start()
        try:
            with Node("policy", bus) as node:
                policy = ScriptedPolicy(node)
                deadline = time.monotonic() + 40.0
                while time.monotonic() < deadline and arm.poll() is None:
                    with policy.lock:
                        if policy.distance < 1e-3:
                            break
                    time.sleep(0.05)
                with policy.lock:
                    distance, states = policy.distance, policy.states
        finally:
            ik.close()
            worker.join(timeout=5.0)
            arm.send_signal(signal.SIGINT)
            try:
                _, log = arm.communicate(timeout=20.0)
            except subprocess.TimeoutExpired:
                arm.kill()
                _, log = arm.communicate()
        run.finish()
    assert distance < 1e-3, (
        f"TCP {distance:.4f} m from the target after {states} states; arm node log:\n{log}"
    )
    assert ik.processed > 10
    # What the controller saw: smooth motion within the per-cycle step, and the arm at the target.
    assert run.summary["max_step_deg"] <= 0.1 + 1e-9
    kinematics = Kinematics()
    kinematics.update(np.deg2rad(run.records["aipos"][-1]))
    assert math.dist(kinematics.position, TARGET) < 2e-3


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["--rsi", "bad"], 2, "address 'bad' is not HOST:PORT"),
        (["--rsi", "127.0.0.1:0", "--cycle-time", "nan"], 2, "cycle_time nan s must be positive"),
        (["--rsi", "127.0.0.1:0", "--connect-timeout", "0.5"], 1, "no <Rob> packet arrived"),
    ],
    ids=["bad-address", "nan-cycle", "no-controller"],
)
def test_the_rsi_arm_node_says_what_is_wrong_without_a_traceback(
    args: list[str], status: int, message: str
) -> None:
    command = [sys.executable, "-m", "stack.drivers.kuka_rsi", *args, "--no-camera"]
    command += ["--listen", f"tcp/127.0.0.1:{free_tcp_port()}"]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == status, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr


def test_the_rsi_arm_node_refuses_to_start_with_an_axis_outside_its_range(tmp_path: Path) -> None:
    udp = free_udp_port()
    start = np.zeros(6)
    start[0] = 175.0  # beyond A1's 170 deg
    with emulator(udp, tmp_path, cycles=2_000, start=start, max_late=50) as run:
        command = [sys.executable, "-m", "stack.drivers.kuka_rsi", "--rsi", f"127.0.0.1:{udp}", "--no-camera"]
        command += ["--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--connect-timeout", "20"]
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
        run.finish()
    assert done.returncode == 1, done.stderr
    assert "A1 at 175.0000 deg is outside its range" in done.stderr and "Traceback" not in done.stderr
    assert np.allclose(run.records["aipos"][:, 0], 175.0)  # nothing moved


def test_the_estop_stops_the_rsi_arm_where_it_is_heading_without_turning_it_back(tmp_path: Path) -> None:
    """Held at the measured position, which lags the commanded one, the arm went back 1.3 deg."""
    udp = free_udp_port()
    start = np.array([0.0, -30.0, 100.0, 0.0, 20.0, 0.0])
    with emulator(udp, tmp_path, cycles=1000, start=start, max_late=10_000) as run:
        hub, peer = hub_and_peer()
        driver = driver_for(udp, miss_limit=1000)
        arm = ArmNode(driver, ArmNodeConfig(period=0.05, camera=False), hub)
        client = Node("client", peer)
        with running(arm, client):
            commands = client.publisher(client.keys.cmd_joint, JOINT_COMMAND)
            estop = client.publisher(client.keys.estop, ESTOP)
            states: list[JointState] = []
            client.subscribe(client.keys.joint_states, JOINT_STATE, lambda s: states.append(s.value))
            assert bus_wait_until(lambda: states, timeout=10.0)
            target = np.deg2rad(start + np.array([30.0, 0, 0, 0, 0, 0]))
            end = time.monotonic() + 0.8
            while time.monotonic() < end:  # the arm on its way to A1 = +30 deg
                commands.put(StampedJointCommand(target, 1.0, states[-1].stamp))
                time.sleep(0.02)
            estop.put(True)
            time.sleep(0.5)
        run.finish()
    a1 = start[0] + run.records["correction"][:, 0]
    assert a1.max() - start[0] > 3.0  # it moved
    assert a1[-1] >= a1.max() - 1e-9  # and stopped at its furthest point
