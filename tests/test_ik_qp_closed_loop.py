"""Closed loop: repeated IK steps reach every reachable grid target, gripper down, error never growing."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from stack.ik_qp import IkConfig, IkSolver, Kinematics, pointing_error
from stack.robot.scene import WORKSPACE, Workspace

CONFIG = IkConfig(dt=0.05, max_step=0.03)
GRID = WORKSPACE.grid((5, 5, 4))
"""A grid over the closed workspace box, corners and edges included."""
INNER_GRID = Workspace(low=(0.36, -0.24, 0.075), high=(0.84, 0.24, 0.525)).grid((5, 5, 4))
"""The centres of a 5x5x4 partition of the box: every one must be reachable."""
MAX_STEPS = 150
ROUNDING = 1e-9
"""Growth of the position error from one step to the next that counts as rounding [m]."""


@pytest.fixture(scope="module")
def solver() -> IkSolver:
    return IkSolver(CONFIG)


@pytest.fixture(scope="module")
def home(solver: IkSolver) -> np.ndarray:
    """Gripper down, TCP at the box centre, found from the zero pose by the IK itself."""
    reach = solver.reach(np.zeros(6), [0.6, 0.0, 0.3])
    assert reach.converged, reach
    return reach.q


def reachable_pointing_down(kinematics: Kinematics, target: np.ndarray, starts: list[np.ndarray]) -> bool:
    """Whether some q within the limits puts the TCP at ``target`` with the tool axis down.

    An oracle independent of the QP: bounded nonlinear least squares from several starts.
    """
    margin = CONFIG.limit_margin

    def residual(q: np.ndarray) -> np.ndarray:
        kinematics.update(q)
        return np.r_[kinematics.position - target, pointing_error(kinematics.rotation, (0.0, 0.0, -1.0))]

    bounds = (kinematics.lower + margin, kinematics.upper - margin)
    for start in starts:
        fit = least_squares(residual, np.clip(start, *bounds), bounds=bounds, xtol=1e-12, ftol=1e-12)
        if np.linalg.norm(fit.fun) < 1e-6:
            return True
    return False


def run_to(solver: IkSolver, q: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, list[float], list[bool]]:
    """Steps toward ``target`` as a perfectly tracking arm; position errors and whether a bound was hit."""
    errors, at_limit = [], []
    for _ in range(MAX_STEPS):
        result = solver.solve_to_target(q, target)
        errors.append(math.dist(solver.kinematics.position, target))
        at_limit.append(bool(result.active_lower.any() or result.active_upper.any()))
        q = q + result.dq
    solver.kinematics.update(q)
    errors.append(math.dist(solver.kinematics.position, target))
    return q, errors, at_limit


def test_home_points_down_at_the_box_centre(solver: IkSolver, home: np.ndarray) -> None:
    solver.kinematics.update(home)
    np.testing.assert_allclose(solver.kinematics.position, [0.6, 0.0, 0.3], atol=1e-4)
    assert np.linalg.norm(pointing_error(solver.kinematics.rotation, (0.0, 0.0, -1.0))) < 1e-3


def test_every_reachable_grid_target_is_reached(solver: IkSolver, home: np.ndarray) -> None:
    oracle = Kinematics()
    rng = np.random.default_rng(0)
    starts = [home, *rng.uniform(0.8 * oracle.lower, 0.8 * oracle.upper, size=(12, 6))]
    unreachable, missed = [], []
    for target in GRID:
        q, errors, at_limit = run_to(solver, home, target)
        solver.kinematics.update(q)
        tilt = math.degrees(np.linalg.norm(pointing_error(solver.kinematics.rotation, (0.0, 0.0, -1.0))))
        if errors[-1] < 1e-3 and tilt < 2.0:
            # Reached: on the way the error never grew (beyond rounding) on a step that hit no bound.
            growth = [b - a for a, b, hit in zip(errors, errors[1:], at_limit, strict=False) if not hit]
            assert max(growth) <= ROUNDING, f"error grew by {max(growth):.3g} m toward {target}"
            continue
        if reachable_pointing_down(oracle, target, starts):
            missed.append((target.tolist(), errors[-1], tilt))
        else:
            unreachable.append(target.tolist())
    assert not missed, f"reachable targets not reached (target, error [m], tilt [deg]): {missed}"
    assert len(unreachable) <= len(GRID) // 5, f"too few reachable grid points; unreachable: {unreachable}"
    print(f"{len(GRID) - len(unreachable)}/{len(GRID)} grid targets reachable; unreachable: {unreachable}")


def test_inner_grid_is_reached_gripper_down(solver: IkSolver, home: np.ndarray) -> None:
    for target in INNER_GRID:
        reach = solver.reach(
            home, target, max_steps=MAX_STEPS, position_tolerance=1e-3, tilt_tolerance=math.radians(2)
        )
        assert reach.converged, (target, reach)


def test_unreachable_target_stays_bounded_and_finite(solver: IkSolver, home: np.ndarray) -> None:
    target = np.array([0.9, 0.3, 0.0])  # a bottom corner, beyond the reach with the gripper down
    q, errors, _ = run_to(solver, home, target)
    assert np.isfinite(q).all()
    assert np.all(q >= solver.limits.lower - 1e-12) and np.all(q <= solver.limits.upper + 1e-12)
    assert errors[-1] < errors[0]


def test_recovers_into_range_from_outside_a_limit(solver: IkSolver, home: np.ndarray) -> None:
    q = home.copy()
    q[3] = solver.limits.upper[3] + 0.4  # the wrist roll, well past its limit
    for _ in range(20):
        q = q + solver.solve(q, np.zeros(3)).dq
    assert q[3] <= solver.limits.upper[3] + 1e-12
    solver.kinematics.update(q)
    assert np.isfinite(solver.kinematics.position).all()


def test_tracks_a_moving_target_like_a_policy(solver: IkSolver, home: np.ndarray) -> None:
    """Small random Cartesian actions, as the policy sends them: each step follows the request."""
    rng = np.random.default_rng(5)
    q = home.copy()
    for _ in range(300):
        solver.kinematics.update(q)
        before = solver.kinematics.position.copy()
        result = solver.solve(q, rng.uniform(-0.01, 0.01, 3))
        q = q + result.dq
        solver.kinematics.update(q)
        moved = solver.kinematics.position - before
        if not (result.active_lower.any() or result.active_upper.any()):
            # Only the second-order error of a centimetre step is left.
            assert np.linalg.norm(moved - result.dx) <= 0.05 * np.linalg.norm(result.dx) + 1e-9
        assert result.tilt < math.radians(2)
