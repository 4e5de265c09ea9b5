"""The IK step: Cartesian request in, bounded joint step out, never raising in the control loop."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stack.ik_qp.backends import QpBackend, make_backend
from stack.ik_qp.config import IkConfig
from stack.ik_qp.exceptions import InvalidInput
from stack.ik_qp.kinematics import Kinematics, as_finite_vector
from stack.ik_qp.limits import JointLimits
from stack.ik_qp.problem import IkProblem, build_ik, pointing_error, unit_axis

ACTIVE_TOLERANCE = 1e-9
"""A bound counts as active when dq is within this of it [rad]."""


class IkStatus(enum.Enum):
    """How a step was solved."""

    SOLVED = "solved"
    """The backend reached its tolerance."""
    INACCURATE = "inaccurate"
    """The backend stopped short of its tolerance; its (finite) step is kept, clipped into the box."""
    FAILED = "failed"
    """The backend failed or raised; the step is the fallback: zero motion, except that a joint
    outside its range still moves back toward it as far as its speed allows."""
    NON_FINITE = "non_finite"
    """The backend returned NaN or infinity; the step is the fallback, as for ``FAILED``."""

    @property
    def ok(self) -> bool:
        """The step comes from the solver rather than from the fallback."""
        return self in (IkStatus.SOLVED, IkStatus.INACCURATE)


@dataclass(frozen=True)
class IkResult:
    """One IK step. All arrays are finite."""

    dq: NDArray[np.float64]
    """Joint step [rad], shape (n,); the next set-point is ``q + dq``."""
    dx: NDArray[np.float64]
    """Cartesian step the IK aimed for after clipping to the step length and the box [m], shape (3,)."""
    achieved_dx: NDArray[np.float64]
    """TCP step that ``dq`` gives to first order, ``J_p dq`` [m], shape (3,)."""
    residual: float
    """``|J_p dq - dx|`` [m]."""
    tilt: float
    """Angle between the tool axis and the wanted direction (down) at ``q``, before the step [rad]."""
    active_lower: NDArray[np.bool_]
    """Joints held by their lower bound (range or speed), shape (n,)."""
    active_upper: NDArray[np.bool_]
    """Joints held by their upper bound (range or speed), shape (n,)."""
    status: IkStatus
    """How the step was solved."""
    message: str
    """The backend's own status, or why the fallback was taken."""


@dataclass(frozen=True)
class Reach:
    """Outcome of :meth:`IkSolver.reach`: where repeated steps toward a target ended."""

    q: NDArray[np.float64]
    """Final joint state [rad], shape (n,)."""
    position_error: float
    """Final distance from the TCP to the target [m]."""
    tilt: float
    """Final angle between the tool axis and the wanted direction [rad]."""
    steps: int
    """Steps taken."""
    converged: bool
    """Both errors fell below the tolerances within the step budget."""


class IkSolver:
    """Differential IK: turns a TCP step (dx, dy, dz) into a joint step within the joint limits.

    Example::

        ik = IkSolver(IkConfig(dt=0.05, max_step=0.03))
        result = ik.solve(q, dx)
        next_setpoint = q + result.dq

    After each call ``ik.kinematics`` holds the TCP pose at ``q``.
    """

    def __init__(
        self,
        config: IkConfig | None = None,
        kinematics: Kinematics | None = None,
        backend: QpBackend | None = None,
    ) -> None:
        self.config = config if config is not None else IkConfig()
        self.kinematics = (
            kinematics
            if kinematics is not None
            else Kinematics(self.config.urdf, self.config.frame, self.config.arm_joints)
        )
        self.limits = JointLimits.from_kinematics(self.kinematics, self.config.limit_margin)
        self.backend = backend if backend is not None else make_backend(self.config.backend, self.config)

    def solve(self, q: ArrayLike, dx: ArrayLike) -> IkResult:
        """Joint step for a requested TCP step ``dx`` (3,) [m, world frame] from joints ``q`` (n,) [rad].

        Raises:
            InvalidInput: ``q`` or ``dx`` has the wrong shape or holds NaN or infinity.

        """
        step = as_finite_vector(dx, 3, "dx")
        self.kinematics.update(q)
        return self.solve_problem(build_ik(self.kinematics, step, self.config, self.limits))

    def solve_to_target(self, q: ArrayLike, target: ArrayLike) -> IkResult:
        """Joint step toward the TCP position ``target`` (3,) [m, world frame] from ``q`` (n,) [rad].

        Raises:
            InvalidInput: ``q`` or ``target`` has the wrong shape or holds NaN or infinity.

        """
        goal = as_finite_vector(target, 3, "target")
        self.kinematics.update(q)
        step = goal - self.kinematics.position
        return self.solve_problem(build_ik(self.kinematics, step, self.config, self.limits))

    def reach(
        self,
        q: ArrayLike,
        target: ArrayLike,
        max_steps: int = 400,
        position_tolerance: float = 1e-4,
        tilt_tolerance: float = 1e-3,
    ) -> Reach:
        """Joint state that puts the TCP at ``target`` (3,) [m] with the gripper down, starting at ``q``.

        Applies :meth:`solve_to_target` repeatedly, as a perfectly tracking arm would, until the
        position error is below ``position_tolerance`` [m] and the tilt below ``tilt_tolerance``
        [rad], or ``max_steps`` have run. Every intermediate state respects the joint limits.

        Raises:
            InvalidInput: ``q`` or ``target`` has the wrong shape or holds NaN or infinity, or
                ``max_steps`` is negative.

        """
        if max_steps < 0:
            raise InvalidInput(f"max_steps = {max_steps}; it must be >= 0 (0 only measures the start)")
        goal = as_finite_vector(target, 3, "target")
        joints = as_finite_vector(q, self.kinematics.nq, "q")
        for step in range(max_steps + 1):
            self.kinematics.update(joints)
            error = math.dist(self.kinematics.position.tolist(), goal.tolist())
            tilt = math.hypot(*pointing_error(self.kinematics.rotation, unit_axis(self.config)))
            if (error <= position_tolerance and tilt <= tilt_tolerance) or step == max_steps:
                break
            step_result = self.solve_problem(
                build_ik(self.kinematics, goal - self.kinematics.position, self.config, self.limits)
            )
            joints = joints + step_result.dq
        converged = error <= position_tolerance and tilt <= tilt_tolerance
        return Reach(q=joints, position_error=error, tilt=tilt, steps=step, converged=converged)

    def solve_problem(self, problem: IkProblem) -> IkResult:
        """Solve an already built step; any backend failure becomes the zero-motion fallback."""
        try:
            solution = self.backend.solve(problem)
        except Exception as error:  # The control loop must get a step whatever the solver does.
            return _fallback(problem, IkStatus.FAILED, f"{self.backend.name} raised {error!r}")
        dq = solution.dq
        if dq is None or dq.shape != problem.gradient.shape:
            return _fallback(problem, IkStatus.FAILED, f"{solution.message}; no solution of the right shape")
        if not all(map(math.isfinite, dq.tolist())):
            return _fallback(problem, IkStatus.NON_FINITE, f"{solution.message}; solution not finite")
        status = IkStatus.SOLVED if solution.converged else IkStatus.INACCURATE
        # Iterative solvers meet the bounds only to their tolerance; the box is the hard limit.
        return _result(
            problem, np.minimum(np.maximum(dq, problem.lower), problem.upper), status, solution.message
        )


def _fallback(problem: IkProblem, status: IkStatus, message: str) -> IkResult:
    # Zero motion, or the least motion the box allows when a joint starts outside its range.
    dq = np.minimum(np.maximum(0.0, problem.lower), problem.upper)
    return _result(problem, dq, status, f"{message}; holding position")


def _result(problem: IkProblem, dq: NDArray[np.float64], status: IkStatus, message: str) -> IkResult:
    achieved = problem.position_jacobian @ dq
    return IkResult(
        dq=dq,
        dx=problem.dx,
        achieved_dx=achieved,
        residual=math.hypot(*(achieved - problem.dx).tolist()),
        tilt=problem.tilt,
        active_lower=dq <= problem.lower + ACTIVE_TOLERANCE,
        active_upper=dq >= problem.upper - ACTIVE_TOLERANCE,
        status=status,
        message=message,
    )
