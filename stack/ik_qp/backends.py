"""QP backends for the IK step, chosen by name from :data:`BACKENDS`.

``osqp`` keeps one OSQP problem for the whole run and only updates its data each step; ``daqp``
calls DAQP's dense active-set solver directly (exact, the fastest here); the ``qpsolvers-*`` names
and ``proxqp``/``quadprog`` go through ``qpsolvers.solve_problem`` (a fresh problem per call, for
comparison).
"""

from __future__ import annotations

import abc
import functools
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import daqp
import numpy as np
import osqp
import qpsolvers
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


FREE_STEP_SLACK = 1e-10
"""How far the unconstrained step may leave the box and still count as inside [rad]; OSQP's
polish finds no active set for such a bound (its multiplier is zero to rounding)."""


@functools.cache
def _default_algebra() -> str:
    """The linear-algebra backend ``osqp.OSQP()`` picks (the first installed of cuda, mkl, builtin)."""
    return str(osqp.default_algebra())


class _PersistentOsqp:
    """One OSQP problem kept for the whole run; each step replaces ``P``'s values, ``q``, ``l``, ``u``."""

    def __init__(self, problem: IkProblem, tolerance: float, polishing: bool) -> None:
        n = problem.gradient.shape[0]
        # Upper triangle in CSC order (column by column), every entry kept even when zero.
        cols, rows = np.tril_indices(n)
        self.rows, self.cols = rows, cols
        column_starts = np.concatenate(([0], np.cumsum(np.arange(1, n + 1))))
        hessian = spa.csc_matrix((problem.hessian[rows, cols], rows, column_starts), shape=(n, n))
        # Naming the algebra spares OSQP() its search, which imports each missing one (~0.2 ms).
        self.solver = osqp.OSQP(algebra=_default_algebra())
        self.solver.setup(
            P=hessian,
            q=problem.gradient,
            A=spa.identity(n, format="csc"),
            l=problem.lower,
            u=problem.upper,
            eps_abs=tolerance,
            eps_rel=tolerance,
            polishing=polishing,
            polish_refine_iter=5,
            max_iter=20000,
            warm_starting=True,
            verbose=False,
        )
        # osqp.OSQP.update/solve spend ~17 us per step on Python bookkeeping (a derivative cache,
        # a namespace copy of the info); the compiled solver object they wrap does the same work.
        compiled = getattr(self.solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "info", "solution")
        self.compiled = compiled if all(hasattr(compiled, name) for name in needed) else None
        self.fresh = True

    def solve(self, problem: IkProblem) -> tuple[NDArray[np.float64], int, str]:
        """Solve ``problem``: (x, OSQP status value, status text)."""
        if not self.fresh:
            px = problem.hessian[self.rows, self.cols]
            if self.compiled is not None:
                self.compiled.update_data_vec(q=problem.gradient, l=problem.lower, u=problem.upper)
                self.compiled.update_data_mat(P_x=px, P_i=None, A_x=None, A_i=None)
            else:
                self.solver.update(Px=px, q=problem.gradient, l=problem.lower, u=problem.upper)
        self.fresh = False
        if self.compiled is not None:
            self.compiled.solve()
            info = self.compiled.info
            return np.array(self.compiled.solution.x), int(info.status_val), str(info.status)
        result = self.solver.solve(raise_error=False)
        return np.array(result.x), int(result.info.status_val), str(result.info.status)


class OsqpBackend(QpBackend):
    """Persistent OSQP problems: set up on the first call, then only ``Px``, ``q``, ``l``, ``u`` change.

    Tight tolerances with polishing, since OSQP's default (1e-3) lets joints leave their limits;
    1e-9 costs no more time than 1e-7 here (the first termination check already passes) and
    brings unconstrained steps, which polishing does not touch, to the exact step within 1e-8 rad.

    OSQP 1.1's C code prints "Polishing not needed" to stdout on every polished solve that has no
    active bound, whatever ``verbose`` says; so there are two problems, one that polishes and
    one that does not. A Cholesky solve of the unconstrained step picks one: when that step fits
    the box no bound is active and there is nothing to polish.
    """

    name = "osqp"

    def __init__(self, tolerance: float = 1e-9) -> None:
        self._tolerance = tolerance
        self._polished: _PersistentOsqp | None = None
        self._plain: _PersistentOsqp | None = None
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)

    def _problem_for(self, problem: IkProblem) -> _PersistentOsqp:
        _, free_step, info = lapack.dposv(problem.hessian, -problem.gradient)
        slack = FREE_STEP_SLACK
        # Plain floats: six comparisons one by one beat two array reductions; NaN fails both ways.
        inside = info == 0 and all(
            low - slack <= x <= high + slack
            for x, low, high in zip(
                free_step.tolist(), problem.lower.tolist(), problem.upper.tolist(), strict=True
            )
        )
        if inside:
            if self._plain is None:
                self._plain = _PersistentOsqp(problem, self._tolerance, polishing=False)
            return self._plain
        if self._polished is None:
            self._polished = _PersistentOsqp(problem, self._tolerance, polishing=True)
        return self._polished

    def solve(self, problem: IkProblem) -> BackendSolution:
        x, status, text = self._problem_for(problem).solve(problem)
        return BackendSolution(dq=x, converged=status == self._solved, message=f"osqp: {text}")


class DaqpBackend(QpBackend):
    """DAQP's dense active-set solver called directly: exact to rounding, no qpsolvers overhead."""

    name = "daqp"

    _MESSAGES: ClassVar[dict[int, str]] = {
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
        x, _, exitflag, _ = daqp.solve(
            problem.hessian, problem.gradient, self._rows, problem.upper, problem.lower
        )
        message = self._MESSAGES.get(int(exitflag), f"exit flag {exitflag}")
        return BackendSolution(dq=np.array(x), converged=exitflag > 0, message=f"daqp: {message}")


class QpsolversBackend(QpBackend):
    """Any solver through ``qpsolvers.solve_problem`` (a fresh problem per call)."""

    def __init__(self, solver: str, **settings: Any) -> None:
        if solver not in qpsolvers.available_solvers:
            raise BackendUnavailable(
                f"qpsolvers has no solver {solver!r} installed (it has {qpsolvers.available_solvers}); "
                f"install it with `pip install qpsolvers[{solver}]`"
            )
        self.name = f"qpsolvers-{solver}"
        self._solver = solver
        self._settings: dict[str, Any] = settings

    def solve(self, problem: IkProblem) -> BackendSolution:
        with warnings.catch_warnings():
            # qpsolvers warns on an inexact finish; the status carries it instead.
            warnings.simplefilter("ignore")
            solution = qpsolvers.solve_problem(problem.to_qpsolvers(), solver=self._solver, **self._settings)
        dq = None if solution.x is None else np.array(solution.x, dtype=float)
        found = bool(solution.found)
        return BackendSolution(
            dq=dq, converged=found, message=f"{self.name}: {'found' if found else 'not found'}"
        )


BackendFactory = Callable[[IkConfig], QpBackend]
"""Makes a backend for one IK configuration."""

BACKENDS: dict[str, BackendFactory] = {
    "osqp": lambda config: OsqpBackend(config.tolerance),
    "daqp": lambda config: DaqpBackend(),
    "proxqp": lambda config: QpsolversBackend("proxqp", eps_abs=config.tolerance, eps_rel=0.0),
    "quadprog": lambda config: QpsolversBackend("quadprog"),
    "qpsolvers-daqp": lambda config: QpsolversBackend("daqp"),
    # No polishing here: OSQP would print its polish notice on every step with no active bound.
    "qpsolvers-osqp": lambda config: QpsolversBackend(
        "osqp", eps_abs=config.tolerance, eps_rel=config.tolerance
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
    except ImportError as error:  # a solver module that fails to load
        raise BackendUnavailable(
            f"IK backend {name!r} needs {error.name}; install it with `pip install {error.name}`"
        ) from error
    backend.name = name
    return backend
