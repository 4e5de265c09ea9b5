"""IkSolver: bounded, finite joint steps for any input; exact agreement; failures become zero motion."""

import math

import numpy as np
import pytest
import qpsolvers
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stack.ik_qp import (
    BACKENDS,
    BackendSolution,
    IkConfig,
    IkProblem,
    IkSolver,
    IkStatus,
    InvalidConfig,
    InvalidInput,
    QpBackend,
    UnknownBackend,
    build_ik,
    make_backend,
)
from stack.robot.dh import JOINT_LIMITS

CONFIG = IkConfig(dt=0.05, max_step=0.03)
HOME = np.array([0.0, -0.49, 1.266, 0.0, -0.776, 0.0])
"""Gripper down with the TCP near (0.6, 0, 0.3)."""
SOLVERS = {name: IkSolver(IkConfig(dt=0.05, max_step=0.03, backend=name)) for name in ("osqp", "daqp")}
LIMITS = SOLVERS["osqp"].limits


def joint_states() -> st.SearchStrategy[np.ndarray]:
    """Anywhere in the hard range or up to 0.3 rad beyond it, with the ends and margin edges common."""
    per_joint = [
        st.one_of(
            st.floats(-limit - 0.3, limit + 0.3),
            st.sampled_from([-limit, limit, -limit + 0.02, limit - 0.02, -limit - 0.3, limit + 0.3]),
            st.floats(limit - 0.07, limit + 0.03),
        )
        for limit in JOINT_LIMITS
    ]
    return st.tuples(*per_joint).map(np.array)


near_home = st.tuples(*[st.floats(-0.5, 0.5)] * 6).map(lambda d: HOME + np.array(d))
huge = st.floats(-1e300, 1e300, allow_nan=False)
steps = st.one_of(
    st.just(np.zeros(3)),
    st.tuples(huge, huge, huge).map(np.array),
    st.tuples(*[st.floats(-0.2, 0.2)] * 3).map(np.array),
    st.sampled_from(
        [np.array(v, dtype=float) for v in ([0, 0, -1e9], [1e9, 0, 0], [0, 1e9, 1e9], [-5, 5, 5])]
    ),
)


def exact_step(problem: IkProblem) -> np.ndarray:
    """The step from quadprog, a dense active-set solver: exact to rounding."""
    solution = qpsolvers.solve_problem(problem.to_qpsolvers(), solver="quadprog")
    assert solution.found and solution.x is not None
    return solution.x


def assert_bounded_and_finite(q: np.ndarray, result) -> None:
    for field in (result.dq, result.dx, result.achieved_dx):
        assert np.isfinite(field).all()
    assert np.isfinite(result.residual) and np.isfinite(result.tilt)
    after = q + result.dq
    assert np.all(np.abs(result.dq) <= LIMITS.velocity * CONFIG.dt + 1e-12)
    inside = (q >= LIMITS.lower) & (q <= LIMITS.upper)
    assert np.all(after[inside] >= LIMITS.lower[inside] - 1e-12)
    assert np.all(after[inside] <= LIMITS.upper[inside] + 1e-12)
    # A joint that starts outside its range only moves back toward it.
    assert np.all(LIMITS.distance_outside(after)[~inside] < LIMITS.distance_outside(q)[~inside])


@pytest.mark.parametrize("backend", sorted(SOLVERS))
@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(q=st.one_of(joint_states(), near_home), dx=steps)
def test_step_stays_within_limits_and_is_finite(backend: str, q: np.ndarray, dx: np.ndarray) -> None:
    result = SOLVERS[backend].solve(q, dx)
    assert result.status is IkStatus.SOLVED, result.message
    assert_bounded_and_finite(q, result)
    assert np.linalg.norm(result.dx) <= CONFIG.max_step * (1 + 1e-12)


@pytest.mark.parametrize("backend", sorted(SOLVERS))
def test_steps_pushed_into_a_limit_stop_at_it(backend: str) -> None:
    solver = SOLVERS[backend]
    q = HOME.copy()
    q[2] = LIMITS.upper[2] - 0.05
    hits = 0
    for _ in range(300):
        # Lifting the TCP straight up flexes the elbow until joint 3 meets its limit.
        result = solver.solve(q, [0.0, 0.0, 1.0])
        assert_bounded_and_finite(q, result)
        hits += int(result.active_upper.any() or result.active_lower.any())
        q = q + result.dq
    assert hits > 0
    assert np.all(q <= LIMITS.upper + 1e-12) and np.all(q >= LIMITS.lower - 1e-12)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_step_is_refused_by_name(value: float) -> None:
    with pytest.raises(InvalidInput, match=r"dx holds non-finite values at \[1\]"):
        SOLVERS["osqp"].solve(HOME, [0.0, value, 0.0])
    with pytest.raises(InvalidInput, match=r"q holds non-finite values at \[0\]"):
        SOLVERS["osqp"].solve(np.r_[value, HOME[1:]], np.zeros(3))
    with pytest.raises(InvalidInput, match=r"target holds non-finite"):
        SOLVERS["osqp"].solve_to_target(HOME, [value, 0.0, 0.0])


def test_wrong_shapes_are_refused_by_name() -> None:
    with pytest.raises(InvalidInput, match=r"dx must have shape \(3,\), got shape \(2,\)"):
        SOLVERS["osqp"].solve(HOME, [0.0, 0.0])
    with pytest.raises(InvalidInput, match=r"q must have shape \(6,\), got shape \(8,\)"):
        SOLVERS["osqp"].solve(np.zeros(8), np.zeros(3))


@pytest.mark.parametrize("backend", ["osqp", "daqp", "proxqp", "qpsolvers-daqp", "qpsolvers-osqp"])
def test_solution_agrees_with_an_exact_dense_solver(backend: str) -> None:
    solver = IkSolver(IkConfig(dt=0.05, max_step=0.03, backend=backend))
    rng = np.random.default_rng(7)
    active = 0
    for _ in range(150):
        q = (
            rng.uniform(-1, 1) * JOINT_LIMITS * rng.uniform(0.5, 1.0, 6)
            if rng.random() < 0.3
            else HOME + rng.normal(0, 0.4, 6)
        )
        solver.kinematics.update(q)
        problem = build_ik(solver.kinematics, rng.normal(0, 0.05, 3), solver.config, solver.limits)
        result = solver.solve_problem(problem)
        exact = exact_step(problem)
        assert result.status is IkStatus.SOLVED, result.message
        np.testing.assert_allclose(result.dq, exact, atol=1e-6, rtol=0)
        active += int(result.active_lower.any() or result.active_upper.any())
    assert active >= 10, "the comparison must include steps with active bounds"


def test_default_osqp_tolerance_is_not_enough() -> None:
    """Why the persistent problem uses tight tolerances: OSQP's defaults miss the exact step."""
    solver = IkSolver(IkConfig(dt=0.05, max_step=0.03, backend="qpsolvers-osqp-default"))
    rng = np.random.default_rng(8)
    worst = 0.0
    for _ in range(50):
        solver.kinematics.update(HOME + rng.normal(0, 0.4, 6))
        problem = build_ik(solver.kinematics, rng.normal(0, 0.05, 3), solver.config, solver.limits)
        exact = exact_step(problem)
        worst = max(worst, float(np.abs(solver.solve_problem(problem).dq - exact).max()))
    assert worst > 1e-5


class Raising(QpBackend):
    name = "raising"

    def solve(self, problem: IkProblem) -> BackendSolution:
        raise RuntimeError("solver crashed")


class Returning(QpBackend):
    name = "returning"

    def __init__(self, dq, converged: bool = True) -> None:
        self.dq, self.converged = dq, converged

    def solve(self, problem: IkProblem) -> BackendSolution:
        dq = None if self.dq is None else np.array(self.dq, dtype=float)
        return BackendSolution(dq=dq, converged=self.converged, message="fake: done")


@pytest.mark.parametrize(
    ("backend", "status", "reason"),
    [
        (Raising(), IkStatus.FAILED, "raised RuntimeError"),
        (Returning(None), IkStatus.FAILED, "no solution"),
        (Returning(np.zeros(4)), IkStatus.FAILED, "no solution of the right shape"),
        (Returning([0, np.nan, 0, 0, 0, 0]), IkStatus.NON_FINITE, "not finite"),
        (Returning([0, 0, np.inf, 0, 0, 0]), IkStatus.NON_FINITE, "not finite"),
    ],
)
def test_failed_solve_returns_zero_motion_and_says_why(
    backend: QpBackend, status: IkStatus, reason: str
) -> None:
    solver = IkSolver(CONFIG, backend=backend)
    result = solver.solve(HOME, [0.01, 0.0, 0.0])
    assert result.status is status and not status.ok
    assert reason in result.message and "holding position" in result.message
    np.testing.assert_array_equal(result.dq, np.zeros(6))
    # Outside a limit, "zero" is the least motion that heads back toward the range.
    q = HOME.copy()
    q[1] = LIMITS.upper[1] + 0.01
    result = solver.solve(q, [0.01, 0.0, 0.0])
    assert result.status is status
    assert_bounded_and_finite(q, result)
    assert result.dq[1] == pytest.approx(-0.01) and np.count_nonzero(result.dq) == 1


def test_inaccurate_step_is_kept_but_clipped_into_the_box() -> None:
    solver = IkSolver(CONFIG, backend=Returning([10.0, -10.0, 0, 0, 0, 0], converged=False))
    result = solver.solve(HOME, [0.01, 0.0, 0.0])
    assert result.status is IkStatus.INACCURATE and result.status.ok
    assert result.dq[0] == pytest.approx(LIMITS.velocity[0] * CONFIG.dt)
    assert result.dq[1] == pytest.approx(-LIMITS.velocity[1] * CONFIG.dt)
    assert result.active_upper[0] and result.active_lower[1]


def test_result_reports_the_achieved_step_and_residual() -> None:
    solver = SOLVERS["daqp"]
    result = solver.solve(HOME, [0.01, -0.005, 0.002])
    np.testing.assert_array_equal(result.dx, [0.01, -0.005, 0.002])
    np.testing.assert_allclose(result.achieved_dx, solver.kinematics.jacobian[:3] @ result.dq)
    assert result.residual == pytest.approx(np.linalg.norm(result.achieved_dx - result.dx))
    assert result.residual < 1e-4  # a free, small step is followed almost exactly
    assert not result.active_lower.any() and not result.active_upper.any()


def test_registry_names_every_backend_and_refuses_unknown_ones() -> None:
    assert {"osqp", "daqp", "proxqp", "quadprog"} <= set(BACKENDS)
    for name in BACKENDS:
        assert make_backend(name, CONFIG).name == name
    with pytest.raises(UnknownBackend, match="unknown IK backend 'cvxopt'; choose one of"):
        IkSolver(IkConfig(backend="cvxopt"))


def test_bad_config_is_refused_by_name() -> None:
    with pytest.raises(InvalidConfig, match=r"IkConfig\.max_step = -0\.1"):
        IkConfig(max_step=-0.1)
    with pytest.raises(InvalidConfig, match="tool_axis"):
        IkConfig(tool_axis=(0.0, 0.0, 0.0))
    # NaN passes every comparison test; infinity passes > 0.
    with pytest.raises(InvalidConfig, match="tool_axis"):
        IkConfig(tool_axis=(math.nan, 0.0, -1.0))
    with pytest.raises(InvalidConfig, match=r"IkConfig\.orientation_weight = inf"):
        IkConfig(orientation_weight=math.inf)
    with pytest.raises(InvalidConfig, match=r"IkConfig\.dt = nan"):
        IkConfig(dt=math.nan)


def test_reach_refuses_a_negative_step_count() -> None:
    with pytest.raises(InvalidInput, match="max_steps = -1"):
        IkSolver(CONFIG).reach(np.zeros(6), [0.5, 0.0, 0.3], max_steps=-1)


def test_osqp_backend_prints_nothing(capfd: pytest.CaptureFixture[str]) -> None:
    """OSQP's C polish prints on steps with no active bound; the backend must keep stdout clean."""
    solver = IkSolver(CONFIG)
    rng = np.random.default_rng(11)
    active = 0
    for episode in range(12):
        q = HOME.copy()
        joint = episode % 6
        q[joint] = LIMITS.upper[joint] if episode % 2 else LIMITS.lower[joint]  # pressed against a limit
        target = np.array([0.6, 0.0, 0.3]) + rng.uniform(-0.1, 0.1, 3)
        for _ in range(60):
            result = solver.solve_to_target(q, target)
            assert result.status is IkStatus.SOLVED
            active += int(result.active_lower.any() or result.active_upper.any())
            q = q + result.dq
    assert active > 50
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""
