"""build_ik and its parts: step clipping, the pointing-down error, and the QP it builds."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stack.ik_qp import IkConfig, JointLimits, Kinematics, build_ik, clip_step, pointing_error
from stack.robot.scene import WORKSPACE

KINEMATICS = Kinematics()
CONFIG = IkConfig(dt=0.05, max_step=0.03)
LIMITS = JointLimits.from_kinematics(KINEMATICS, CONFIG.limit_margin)
HOME = np.array([0.0, -0.49, 1.266, 0.0, -0.776, 0.0])
"""Gripper down with the TCP near (0.6, 0, 0.3)."""

finite = st.floats(-1e300, 1e300, allow_nan=False)


def test_short_step_inside_the_box_is_kept() -> None:
    position = np.array([0.6, 0.0, 0.3])
    np.testing.assert_array_equal(
        clip_step(position, np.array([0.01, -0.02, 0.0]), 0.03, WORKSPACE), [0.01, -0.02, 0]
    )


def test_long_step_keeps_its_direction() -> None:
    step = clip_step(np.array([0.6, 0.0, 0.3]), np.array([100.0, 1.0, 0.0]), 0.03, WORKSPACE)
    assert math.isclose(np.linalg.norm(step), 0.03)
    np.testing.assert_allclose(step / np.linalg.norm(step), np.array([100.0, 1.0, 0.0]) / math.hypot(100, 1))


def test_target_outside_the_box_lands_on_its_boundary() -> None:
    position = np.array([0.6, 0.0, 0.01])
    step = clip_step(position, np.array([0.0, 0.0, -0.03]), 0.03, WORKSPACE)
    np.testing.assert_allclose(position + step, [0.6, 0.0, 0.0])
    # From outside the box, the step heads back toward it, never longer than max_step.
    outside = np.array([1.2, 0.0, 0.3])
    step = clip_step(outside, np.zeros(3), 0.03, WORKSPACE)
    np.testing.assert_allclose(step, [-0.03, 0.0, 0.0])
    assert np.linalg.norm(clip_step(outside, np.zeros(3), 0.03, None)) == 0.0


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    position=st.tuples(st.floats(-1, 2), st.floats(-1, 1), st.floats(-1, 1.5)).map(np.array),
    dx=st.tuples(finite, finite, finite).map(np.array),
)
def test_clipped_step_is_short_finite_and_never_leaves_the_box(position: np.ndarray, dx: np.ndarray) -> None:
    step = clip_step(position, dx, 0.03, WORKSPACE)
    assert np.isfinite(step).all()
    assert np.linalg.norm(step) <= 0.03 * (1 + 1e-12)
    if WORKSPACE.contains(position):
        assert WORKSPACE.contains(position + step, margin=1e-12)
    else:
        # Outside: the distance to the box does not grow.
        before = np.linalg.norm(position - WORKSPACE.clip(position))
        after = np.linalg.norm(position + step - WORKSPACE.clip(position + step))
        assert after <= before + 1e-12


def test_pointing_error_is_the_rotation_onto_the_axis() -> None:
    down = (0.0, 0.0, -1.0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        axis = rng.normal(size=3)
        angle = rng.uniform(0, 3.0)
        rotation = _rotation(axis / np.linalg.norm(axis) * angle)
        error = np.array(pointing_error(rotation, down))
        turned = _rotation(error) @ rotation[:, 2]
        np.testing.assert_allclose(turned, down, atol=1e-9)
    assert pointing_error(np.diag([1.0, -1.0, -1.0]), down) == [0.0, 0.0, 0.0]
    upside_down = np.array(pointing_error(np.eye(3), down))
    assert math.isclose(np.linalg.norm(upside_down), math.pi)


def _rotation(vector: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(vector)
    if angle < 1e-15:
        return np.eye(3)
    k = vector / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def test_qp_cost_is_the_weighted_least_squares_of_both_tasks() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = HOME + rng.normal(0, 0.4, 6)
        KINEMATICS.update(q)
        dx = rng.normal(0, 0.01, 3)
        problem = build_ik(KINEMATICS, dx, CONFIG, LIMITS)
        assert np.allclose(problem.hessian, problem.hessian.T, atol=1e-14)
        assert np.linalg.eigvalsh(problem.hessian).min() >= CONFIG.damping * (1 - 1e-9)
        jp, jw = KINEMATICS.jacobian[:3], KINEMATICS.jacobian[3:]
        z = KINEMATICS.rotation[:, 2]
        jo = (np.eye(3) - np.outer(z, z)) @ jw
        for dq in rng.normal(0, 0.05, (5, 6)):
            by_hand = 0.5 * (
                np.sum((jp @ dq - problem.dx) ** 2)
                + CONFIG.orientation_weight * np.sum((jo @ dq - problem.orientation_error) ** 2)
                + CONFIG.damping * dq @ dq
            )
            constant = 0.5 * (
                problem.dx @ problem.dx + CONFIG.orientation_weight * np.sum(problem.orientation_error**2)
            )
            assert problem.cost(dq) + constant == pytest.approx(by_hand, rel=1e-10, abs=1e-15)
        np.testing.assert_array_equal((problem.lower, problem.upper), LIMITS.box(KINEMATICS.q, CONFIG.dt))


def test_orientation_error_is_clipped_and_tilt_reported() -> None:
    KINEMATICS.update(HOME + np.array([0, 0, 0, 0, 0.5, 0]))
    problem = build_ik(KINEMATICS, np.zeros(3), CONFIG, LIMITS)
    assert problem.tilt == pytest.approx(0.5, abs=1e-3)
    assert np.linalg.norm(problem.orientation_error) == pytest.approx(CONFIG.max_rotation_step)


def test_to_qpsolvers_is_the_same_problem() -> None:
    KINEMATICS.update(HOME)
    problem = build_ik(KINEMATICS, np.array([0.01, 0.0, -0.02]), CONFIG, LIMITS)
    qp = problem.to_qpsolvers()
    np.testing.assert_array_equal(qp.P, problem.hessian)
    np.testing.assert_array_equal(qp.q, problem.gradient)
    np.testing.assert_array_equal(qp.lb, problem.lower)
    np.testing.assert_array_equal(qp.ub, problem.upper)
