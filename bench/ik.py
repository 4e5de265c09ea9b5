"""Differential IK benchmark: this stack's QP IK against pink, on the same recorded steps.

Records ``--steps`` control steps of the arm moving to random targets (some outside the
workspace box, some episodes starting at a joint limit), then replays every step through each
method: ``--rounds`` timed passes, each method running all steps as one block, the order
reversed every pass so that changing machine load hits all methods alike. Per method: the
median and p95 time of a full step (kinematics + build + solve), and, in an untimed pass, the
largest joint-limit violation of ``q + dq`` and the largest difference from the exact
(quadprog) solution of that method's own QP.

pink runs on the same reduced model (fingers locked), the same limits (ranges shrunk by the same
margin, ``config_limit_gain=1``, the same velocity limits), the same damping and the same
targets: TCP position ``p + dx`` and the tool axis turned down, rotation about it free.

    python bench/ik.py            # table
    python bench/ik.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import qpsolvers

# Runnable as `python bench/ik.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stack.ik_qp import IkConfig, IkSolver, build_ik, clip_step, pointing_error
from stack.robot.scene import WORKSPACE

CONFIG = IkConfig(dt=0.05, max_step=0.03)
DOWN = (0.0, 0.0, -1.0)
OUR_BACKENDS = ("osqp", "daqp", "proxqp", "quadprog")


@dataclass(frozen=True)
class Step:
    """One recorded control step."""

    q: np.ndarray
    """Joint state [rad], (6,)."""
    dx: np.ndarray
    """Requested TCP step [m], (3,), before clipping."""


def record(n_steps: int, seed: int) -> list[Step]:
    """Closed-loop steps toward random targets, with some episodes starting at a joint limit."""
    rng = np.random.default_rng(seed)
    ik = IkSolver(IkConfig(dt=CONFIG.dt, max_step=CONFIG.max_step, backend="daqp"))
    home = ik.reach(np.zeros(6), [0.6, 0.0, 0.3]).q
    limits = ik.limits
    steps: list[Step] = []
    q = home.copy()
    episode = 0
    while len(steps) < n_steps:
        if episode % 4 == 3:
            # Start pressed against a limit: the arm, the wrist roll, the wrist bend or the flange.
            q = home.copy()
            joint = int(rng.choice([0, 3, 4, 5]))
            q[joint] = limits.upper[joint] if rng.random() < 0.5 else limits.lower[joint]
        target = rng.uniform(np.subtract(WORKSPACE.low, 0.1), np.add(WORKSPACE.high, 0.1))
        for _ in range(50):
            ik.kinematics.update(q)
            dx = target - ik.kinematics.position
            steps.append(Step(q=q.copy(), dx=dx))
            q = q + ik.solve(q, dx).dq
            if len(steps) == n_steps:
                break
        episode += 1
    return steps


def exact_solution(problem: qpsolvers.Problem) -> np.ndarray:
    """quadprog's solution (dense active set, exact to rounding)."""
    solution = qpsolvers.solve_problem(problem, solver="quadprog")
    if not solution.found or solution.x is None:
        raise RuntimeError("quadprog found no solution for a recorded step")
    return solution.x


class Method:
    """One IK to time: ``step`` is the timed call, ``exact`` the exact solution of its own QP."""

    name: str

    def step(self, item: Step) -> np.ndarray:
        raise NotImplementedError

    def exact(self, item: Step) -> np.ndarray:
        raise NotImplementedError


class Ours(Method):
    def __init__(self, backend: str) -> None:
        self.name = f"ours_{backend}"
        self.ik = IkSolver(IkConfig(dt=CONFIG.dt, max_step=CONFIG.max_step, backend=backend))
        self.failures = 0

    def step(self, item: Step) -> np.ndarray:
        result = self.ik.solve(item.q, item.dx)
        self.failures += int(not result.status.ok)
        return result.dq

    def exact(self, item: Step) -> np.ndarray:
        self.ik.kinematics.update(item.q)
        problem = build_ik(self.ik.kinematics, item.dx, self.ik.config, self.ik.limits)
        return exact_solution(problem.to_qpsolvers())


class Pink(Method):
    def __init__(self, solver: str, ours: IkSolver) -> None:
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit

        self.name = f"pink_{solver}"
        self.solver = solver
        self.pink = pink
        model = pin.Model(ours.kinematics.model)
        # The same ranges as ours: D-H limits shrunk by the margin.
        model.lowerPositionLimit = ours.limits.lower.copy()
        model.upperPositionLimit = ours.limits.upper.copy()
        self.configuration = pink.Configuration(model, model.createData(), np.zeros(6))
        self.task = pink.FrameTask(ours.config.frame, position_cost=1.0, orientation_cost=[1.0, 1.0, 0.0])
        self.limits = [ConfigurationLimit(model, config_limit_gain=1.0), VelocityLimit(model)]
        self.failures = 0

    def _set_target(self, item: Step) -> None:
        current = self.configuration.get_transform_frame_to_world(self.task.frame)
        step = clip_step(current.translation, item.dx, CONFIG.max_step, CONFIG.workspace)
        turn = np.array(pointing_error(current.rotation, DOWN))
        norm = np.linalg.norm(turn)
        if norm > CONFIG.max_rotation_step:
            turn *= CONFIG.max_rotation_step / norm
        self.task.set_target(pin.SE3(pin.exp3(turn) @ current.rotation, current.translation + step))

    def step(self, item: Step) -> np.ndarray:
        self.configuration.update(item.q)
        self._set_target(item)
        try:
            velocity = self.pink.solve_ik(
                self.configuration,
                [self.task],
                CONFIG.dt,
                solver=self.solver,
                damping=CONFIG.damping,
                limits=self.limits,
            )
        except self.pink.exceptions.NoSolutionFound:
            self.failures += 1
            return np.zeros(6)
        return velocity * CONFIG.dt

    def exact(self, item: Step) -> np.ndarray:
        self.configuration.update(item.q)
        self._set_target(item)
        problem = self.pink.build_ik(
            self.configuration, [self.task], CONFIG.dt, damping=CONFIG.damping, limits=self.limits
        )
        return exact_solution(problem)


@dataclass
class Row:
    name: str
    median_us: float
    p95_us: float
    max_limit_violation_rad: float
    max_diff_exact_rad: float
    failures: int


def run(steps: list[Step], methods: list[Method], warmup: int, rounds: int) -> list[Row]:
    """Time every method on every step, in ``rounds`` passes of whole blocks (order reversed each pass)."""
    limits = IkSolver(CONFIG).limits
    clock: Callable[[], int] = time.perf_counter_ns
    times: dict[str, list[float]] = {m.name: [] for m in methods}
    for method in methods:
        for item in steps[:warmup]:
            method.step(item)
    for round_index in range(rounds):
        for method in methods if round_index % 2 == 0 else methods[::-1]:
            samples = times[method.name]
            for item in steps:
                start = clock()
                method.step(item)
                samples.append((clock() - start) / 1e3)
    rows = []
    for method in methods:
        method.failures = 0  # type: ignore[attr-defined]
        violation = diff = 0.0
        for item in steps:
            dq = method.step(item)
            violation = max(violation, float(limits.distance_outside(item.q + dq).max()))
            diff = max(diff, float(np.abs(dq - method.exact(item)).max()))
        rows.append(
            Row(
                name=method.name,
                median_us=float(np.median(times[method.name])),
                p95_us=float(np.percentile(times[method.name], 95)),
                max_limit_violation_rad=violation,
                max_diff_exact_rad=diff,
                failures=method.failures,  # type: ignore[attr-defined]
            )
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python bench/ik.py",
        description="Time the QP IK (OSQP, DAQP, ...) against pink on the same recorded steps.",
    )
    parser.add_argument("--steps", type=int, default=2000, help="recorded control steps to replay")
    parser.add_argument("--warmup", type=int, default=200, help="steps run untimed first")
    parser.add_argument("--rounds", type=int, default=3, help="timed passes over all steps per method")
    parser.add_argument("--seed", type=int, default=0, help="seed of the targets and limit episodes")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    # qpsolvers converts pink's dense matrices for OSQP on every call and warns each time.
    warnings.filterwarnings("ignore", message="Converted matrix")

    try:
        import pink  # noqa: F401
    except ImportError:
        print(
            "error: pink is not installed; `make bench` installs it (with the other peers)", file=sys.stderr
        )
        return 2
    steps = record(args.steps, args.seed)
    ours = [Ours(name) for name in OUR_BACKENDS]
    reference = ours[0].ik
    methods: list[Method] = [*ours, Pink("daqp", reference), Pink("osqp", reference)]
    rows = run(steps, methods, args.warmup, args.rounds)
    by_name = {row.name: row for row in rows}
    active = sum(
        int(r.active_lower.any() or r.active_upper.any()) for r in (reference.solve(s.q, s.dx) for s in steps)
    )
    best = min((row for row in rows if row.name.startswith("ours_")), key=lambda row: row.median_us)
    report: dict[str, object] = {
        "steps": len(steps),
        "steps_with_active_bounds": active,
        "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
        "ours_osqp_median_us": by_name["ours_osqp"].median_us,
        "ours_best_median_us": best.median_us,
        "ours_best_backend": best.name.removeprefix("ours_"),
        "pink_daqp_median_us": by_name["pink_daqp"].median_us,
        "pink_osqp_median_us": by_name["pink_osqp"].median_us,
        "max_limit_violation_rad": max(
            row.max_limit_violation_rad for row in rows if row.name.startswith("ours_")
        ),
        "speedup_osqp_vs_pink_daqp": by_name["pink_daqp"].median_us / by_name["ours_osqp"].median_us,
        "speedup_best_vs_pink_daqp": by_name["pink_daqp"].median_us / best.median_us,
        "methods": {row.name: {k: v for k, v in vars(row).items() if k != "name"} for row in rows},
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(
        f"{len(steps)} recorded steps ({active} with an active bound), "
        f"dt {CONFIG.dt} s, max step {CONFIG.max_step} m"
    )
    header = (
        f"| {'method':14s} | median [us] | p95 [us] | max limit violation [rad] "
        "| max diff from exact [rad] | failed |"
    )
    print(header)
    print("|" + "|".join("-" * (len(cell)) for cell in header.split("|")[1:-1]) + "|")
    for row in rows:
        print(
            f"| {row.name:14s} | {row.median_us:11.1f} | {row.p95_us:8.1f} "
            f"| {row.max_limit_violation_rad:25.2e} | {row.max_diff_exact_rad:25.2e} | {row.failures:6d} |"
        )
    print(
        f"median ratio pink_daqp / ours_osqp = {report['speedup_osqp_vs_pink_daqp']:.2f}, "
        f"pink_daqp / ours_{report['ours_best_backend']} = {report['speedup_best_vs_pink_daqp']:.2f}"
    )
    return 0 if math.isfinite(best.median_us) else 1


if __name__ == "__main__":
    raise SystemExit(main())
