"""QP backends for the IK step, chosen by name from :data:`BACKENDS`.

``osqp`` keeps one OSQP problem for the whole run and only updates its data each step; ``daqp``
calls DAQP's dense active-set solver directly (exact, the fastest here); the ``qpsolvers-*`` names
and ``proxqp``/``quadprog`` go through ``qpsolvers.solve_problem`` (a fresh problem per call, for
comparison).
"""

from __future__ import annotations

import abc
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import daqp
import numpy as np
import osqp
import scipy.sparse as spa
from numpy.typing import NDArray
from scipy.linalg import lapack

from stack.ik_qp.config import IkConfig
from stack.ik_qp.exceptions import BackendUnavailable, UnknownBackend
from stack.ik_qp.problem import IkProblem


@dataclass(frozen=True)
class BackendSolution:
    """What a backend returns: its step and whether it reached its tolerance."""

    dq: NDArray[np.float64] | None
    """Joint step [rad], shape (n,); ``None`` when the solver gave none."""
    converged: bool
    """The solver reports an optimal solution to its tolerance."""
    message: str
    """The solver's own status, for the result's log line."""


class QpBackend(abc.ABC):
    """A QP solver for ``min 1/2 x' H x + c' x  s.t.  lower <= x <= upper``."""

    name: str = ""

    @abc.abstractmethod
    def solve(self, problem: IkProblem) -> BackendSolution:
        """Solve ``problem``; may raise, the caller turns errors into a zero-motion result."""


class OsqpBackend(QpBackend):
    """Persistent OSQP problems: set up on the first call, then only ``Px``, ``q``, ``l``, ``u`` change.

    Tight tolerances with polishing, since OSQP's default (1e-3) lets joints leave their limits.
    OSQP 1.1's C code prints "Polishing not needed" to stdout on every polished solve that has no
    active bound, whatever ``verbose`` says; so there are two problems, one that polishes and
    one that does not. A Cholesky solve of the unconstrained step picks one: when that step fits
    the box no bound is active and there is nothing to polish.
    """

    name = "osqp"

    def __init__(self, tolerance: float = 1e-7) -> None:
        self._tolerance = tolerance
        self._polished: osqp.OSQP | None = None
        self._plain: osqp.OSQP | None = None
        self._rows: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._cols: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)

    def _setup(self, problem: IkProblem, polishing: bool) -> osqp.OSQP:
        n = problem.gradient.shape[0]
        # Upper triangle in CSC order (column by column), every entry kept even when zero.
        cols, rows = np.tril_indices(n)
        self._rows, self._cols = rows, cols
        hessian = spa.csc_matrix((problem.hessian[rows, cols], (rows, cols)), shape=(n, n))
        solver = osqp.OSQP()
        solver.setup(
            P=hessian,
            q=problem.gradient,
            A=spa.identity(n, format="csc"),
            l=problem.lower,
            u=problem.upper,
            eps_abs=self._tolerance,
            eps_rel=self._tolerance,
            polishing=polishing,
            polish_refine_iter=5,
            max_iter=20000,
            warm_starting=True,
            verbose=False,
        )
        return solver

    def _solver_for(self, problem: IkProblem) -> osqp.OSQP:
        _, free_step, info = lapack.dposv(problem.hessian, -problem.gradient)
        inside = info == 0 and bool(np.all(free_step >= problem.lower) and np.all(free_step <= problem.upper))
        if inside:
            if self._plain is None:
                self._plain = self._setup(problem, polishing=False)
                return self._plain
            solver = self._plain
        else:
            if self._polished is None:
                self._polished = self._setup(problem, polishing=True)
                return self._polished
            solver = self._polished
        solver.update(
            Px=problem.hessian[self._rows, self._cols], q=problem.gradient, l=problem.lower, u=problem.upper
        )
        return solver

    def solve(self, problem: IkProblem) -> BackendSolution:
        result = self._solver_for(problem).solve(raise_error=False)
        converged = result.info.status_val == self._solved
        return BackendSolution(dq=np.array(result.x), converged=converged, message=f"osqp: {result.info.status}")


class DaqpBackend(QpBackend):
    """DAQP's dense active-set solver called directly: exact to rounding, no qpsolvers overhead."""

    name = "daqp"

    _MESSAGES = {
        1: "optimal",
        2: "soft optimal",
        -1: "infeasible",
        -2: "cycling",
        -3: "unbounded",
        -4: "iteration limit",
        -5: "nonconvex",
        -6: "initial point infeasible",
    }

    def __init__(self) -> None:
        self._rows = np.zeros((0, 0))

    def solve(self, problem: IkProblem) -> BackendSolution:
        n = problem.gradient.shape[0]
        if self._rows.shape[1] != n:
            self._rows = np.zeros((0, n))
        # More bounds than rows of A: DAQP reads them as simple bounds on x.
        x, _, exitflag, _ = daqp.solve(problem.hessian, problem.gradient, self._rows, problem.upper, problem.lower)
        message = self._MESSAGES.get(int(exitflag), f"exit flag {exitflag}")
        return BackendSolution(dq=np.array(x), converged=exitflag > 0, message=f"daqp: {message}")


class QpsolversBackend(QpBackend):
    """Any solver through ``qpsolvers.solve_problem`` (a fresh problem per call)."""

    def __init__(self, solver: str, **settings: float) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise BackendUnavailable(
                f"qpsolvers has no solver {solver!r} installed (it has {qpsolvers.available_solvers}); "
                f"install it with `pip install qpsolvers[{solver}]`"
            )
        self._qpsolvers = qpsolvers
        self.name = f"qpsolvers-{solver}"
        self._solver = solver
        self._settings = settings

    def solve(self, problem: IkProblem) -> BackendSolution:
        with warnings.catch_warnings():
            # qpsolvers warns on an inexact finish; the status carries it instead.
            warnings.simplefilter("ignore")
            solution = self._qpsolvers.solve_problem(problem.to_qpsolvers(), solver=self._solver, **self._settings)
        dq = None if solution.x is None else np.array(solution.x, dtype=float)
        found = bool(solution.found)
        return BackendSolution(dq=dq, converged=found, message=f"{self.name}: {'found' if found else 'not found'}")


def _proxqp(config: IkConfig) -> QpBackend:
    # ProxQP has no polishing: a KKT residual r moves dq by up to r / damping, so scale it down.
    return QpsolversBackend("proxqp", eps_abs=config.tolerance * config.damping, eps_rel=0.0)


BackendFactory = Callable[[IkConfig], QpBackend]
"""Makes a backend for one IK configuration."""

BACKENDS: dict[str, BackendFactory] = {
    "osqp": lambda config: OsqpBackend(config.tolerance),
    "daqp": lambda config: DaqpBackend(),
    "proxqp": _proxqp,
    "quadprog": lambda config: QpsolversBackend("quadprog"),
    "qpsolvers-daqp": lambda config: QpsolversBackend("daqp"),
    "qpsolvers-osqp": lambda config: QpsolversBackend(
        "osqp", eps_abs=config.tolerance, eps_rel=config.tolerance, polishing=True
    ),
    "qpsolvers-osqp-default": lambda config: QpsolversBackend("osqp"),
}
"""Registry: backend name -> factory. ``qpsolvers-osqp-default`` keeps OSQP's default tolerance."""


def make_backend(name: str, config: IkConfig) -> QpBackend:
    """The backend registered as ``name``, set up for ``config``.

    Raises:
        UnknownBackend: ``name`` is not in :data:`BACKENDS`.
        BackendUnavailable: its solver is not installed.
    """
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise UnknownBackend(f"unknown IK backend {name!r}; choose one of {sorted(BACKENDS)}") from None
    try:
        backend = factory(config)
    except ImportError as error:  # a qpsolvers solver module that fails to load
        raise BackendUnavailable(
            f"IK backend {name!r} needs {error.name}; install it with `pip install {error.name}`"
        ) from error
    backend.name = name
    return backend
