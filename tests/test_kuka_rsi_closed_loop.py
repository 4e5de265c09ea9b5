"""The IK drives the arm behind the RSI emulator to a target, through the same driver interface as the sim.

The loop is the one the IK controller node runs: read the joint state, solve a step toward the
target, send the joint command; only the driver differs. The emulator is a separate process on
loopback UDP; the loop is bounded in steps and time.
"""

import math
import time
from pathlib import Path

import numpy as np
import pytest
from test_kuka_rsi_driver import emulator, free_udp_port

from stack.drivers import ArmDriver, JointCommand, make_driver
from stack.drivers.kuka_rsi import RsiConfig
from stack.ik_qp import IkConfig, IkSolver, pointing_error

TARGET = np.array([0.45, 0.15, 0.15])
"""A TCP target inside the workspace box, away from home [m]."""
DT = 0.05
"""Control period of the loop [s], the IK's."""


def drive_to(driver: ArmDriver, solver: IkSolver, target: np.ndarray, max_steps: int) -> list[float]:
    """Run the IK controller's loop on ``driver``; the TCP's distance to ``target`` after each step [m]."""
    errors = []
    deadline = time.monotonic()
    for _ in range(max_steps):
        q = driver.read_state().positions
        result = solver.solve_to_target(q, target)
        errors.append(math.dist(solver.kinematics.position, target))
        if errors[-1] < 1e-3 and np.abs(result.dq).max() < 1e-4:
            break
        driver.send(JointCommand(q + result.dq, gripper=1.0))
        deadline += DT
        time.sleep(max(0.0, deadline - time.monotonic()))
    return errors


@pytest.fixture(scope="module")
def solver() -> IkSolver:
    return IkSolver(IkConfig(dt=DT))


def test_ik_drives_the_rsi_arm_to_a_target(solver: IkSolver, tmp_path: Path) -> None:
    home = solver.reach(np.zeros(6), [0.6, 0.0, 0.3])
    assert home.converged
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=20_000, start=np.rad2deg(home.q), max_late=50) as run:
        config = RsiConfig(host="127.0.0.1", port=port, max_step_deg=0.1, connect_timeout=20.0)
        with make_driver("kuka_rsi", config=config) as driver:
            driver.activate()
            errors = drive_to(driver, solver, TARGET, max_steps=200)
            q = driver.read_state().positions
            report = driver.diagnostics()
        run.finish()
    solver.kinematics.update(q)
    assert math.dist(solver.kinematics.position, TARGET) < 2e-3, errors[-5:]
    assert np.linalg.norm(pointing_error(solver.kinematics.rotation, (0.0, 0.0, -1.0))) < 1e-2
    # The error shrank steadily: no step made it grow by more than the arm's tracking lag allows.
    assert errors[0] > 0.2 and max(np.diff(errors)) < 5e-3
    assert report["tripped"] is False and report["malformed"] == 0
    assert run.summary["max_step_deg"] <= 0.1 + 1e-9
