"""Tables, figures and the markdown report of the grasp test and of the reward-mode experiment.

- :func:`eval_table`: the paper's Table 2 from one test's JSON (``python -m stack.policy.evaluate --json``).
- :func:`joint_angle_figure`: the joint angles over one episode (the paper's Figure 4), PNG.
- :func:`write_gif`: an episode's frames as an animated GIF.
- :func:`reward_curves_figure`: per-epoch return and success rate, mean and spread over seeds per
  reward mode (the paper's Figure 2), PNG.
- :func:`write_report`: the experiment's ``README.md``, figures and ``summary.json`` (with each run's
  curves, :func:`run_curve`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray
from PIL import Image

from stack.policy.plots import log_number
from stack.policy.stats import CONFIDENCE, t_interval, wilson_interval

PAPER_TRIALS: tuple[int, ...] = (10, 30, 50)
"""The paper's trial counts (Table 2)."""
PAPER_TABLE: dict[str, tuple[int, int, int]] = {
    "paper: improved PPO": (9, 26, 47),
    "paper: traditional PPO": (4, 17, 22),
}
"""The paper's Table 2: grasp successes in 10, 30 and 50 trials (hierarchical and sparse reward)."""
GOAL_RATE = 49 / 50
"""The project's goal for the best hierarchical reading: 49 grasps in 50 trials (the paper: 47/50)."""
MAX_GIF_FRAMES = 300
"""Longer episodes are subsampled to this many GIF frames."""
REPORT = "README.md"
CURVES = "reward_curves.png"
SUMMARY = "summary.json"
CURVE_COLUMNS = ("return_mean", "success_rate")
"""The per-epoch log columns that the curves draw; ``summary.json`` keeps them for each run (``curve``),
so that the figures can be drawn again once the run folders are gone."""


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table with columns padded to equal width (readable as plain text too)."""
    cells = [list(header), *(list(r) for r in rows)]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]

    def line(row: Sequence[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(cells[0]), rule, *(line(r) for r in cells[1:])])


def eval_table(data: Mapping[str, Any], paper: bool = True) -> str:
    """The paper's Table 2 for one test: ``successes/trials (mean steps of the successful episodes)``.

    Args:
        data: the JSON object of ``python -m stack.policy.evaluate --json``.
        paper: add the paper's rows below (when the columns are among 10, 30, 50).
    """
    counts = [int(n) for n in next(iter(data["table"].values()))]
    rows: list[list[str]] = []
    for name, cells in data["table"].items():
        row = [data["labels"].get(name, name)]
        for n in counts:
            cell = cells[str(n)]
            steps = cell["mean_steps_success"]
            row.append(f"{cell['successes']}/{n} ({'-' if steps is None else f'{steps:.1f}'})")
        rows.append(row)
    if paper and all(n in PAPER_TRIALS for n in counts):
        for label, values in PAPER_TABLE.items():
            rows.append([label, *(f"{values[PAPER_TRIALS.index(n)]}/{n}" for n in counts)])
    return markdown_table(["", *(f"{n} trials" for n in counts)], rows)


def joint_angle_figure(joints: NDArray[np.float64], path: Path, title: str) -> Path:
    """The joint angles over one episode, one line per joint, in degrees against the step (Figure 4).

    Args:
        joints: (steps + 1, n_joints) joint positions [rad], row 0 after the reset.
        path: PNG file to write.
        title: figure title.

    Returns:
        ``path``.
    """
    from stack.robot.dh import JOINT_NAMES

    joints = np.asarray(joints, dtype=np.float64)
    names = (
        list(JOINT_NAMES)
        if joints.shape[1] == len(JOINT_NAMES)
        else [f"q{i + 1}" for i in range(joints.shape[1])]
    )
    figure = Figure(figsize=(7.0, 4.0), dpi=120)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    steps = np.arange(joints.shape[0])
    for i, name in enumerate(names):
        axes.plot(steps, np.degrees(joints[:, i]), label=name, linewidth=1.5)
    axes.set_xlabel("step")
    axes.set_ylabel("joint angle [deg]")
    axes.grid(alpha=0.3)
    # Beside the axes, not on them: the grasp (the last steps) is where a legend inside would sit.
    axes.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    axes.set_title(title, fontsize=9)
    figure.tight_layout()
    return _save(figure, path)


def write_gif(frames: Sequence[NDArray[np.uint8]], path: Path, size: int, fps: float) -> Path:
    """Frames (H, W, 3) uint8 as a looping GIF whose longer side is ``size`` px.

    Small frames are enlarged pixel by pixel (nearest), large ones filtered down; more than
    ``MAX_GIF_FRAMES`` frames are subsampled evenly (the first and last are kept).
    """
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    index = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), MAX_GIF_FRAMES)).round().astype(int))
    images = []
    for i in index:
        image = Image.fromarray(np.ascontiguousarray(frames[i][..., :3]), mode="RGB")
        scale = size / max(image.size)
        target = (max(1, round(image.width * scale)), max(1, round(image.height * scale)))
        resample = Image.Resampling.NEAREST if scale >= 1 else Image.Resampling.LANCZOS
        images.append(image.resize(target, resample))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    duration = max(20, round(1000.0 / fps))
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0, optimize=True)
    return path


def _save(figure: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return path


# The experiment -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunResult:
    """One finished training run and its grasp test."""

    reward_mode: str
    seed: int
    run_dir: Path
    rows: list[dict[str, Any]]
    """Per-epoch log rows (``progress.csv``)."""
    evaluation: dict[str, Any]
    """The test's JSON object (``EvalReport.to_json()``) on the experiment's test seed."""
    update_dtype: str | None = None
    """Number format of its updates (``bfloat16``, ``float32``); None where the checkpoint has no record."""

    def successes(self, trials: int) -> int:
        return int(self.evaluation["table"][self.reward_mode_key][str(trials)]["successes"])

    @property
    def reward_mode_key(self) -> str:
        """Row of the trained policy in ``evaluation``."""
        return str(self.evaluation["row"])

    def cell(self, trials: int) -> dict[str, Any]:
        return dict(self.evaluation["table"][self.reward_mode_key][str(trials)])


@dataclass(frozen=True)
class ModeSummary:
    """The runs of one reward mode, summed up at each trial count."""

    reward_mode: str
    seeds: list[int]
    successes: dict[int, list[int]]
    """Trial count -> successes per seed."""
    rate_t: tuple[float, float, float] | None
    """Mean success rate at the most trials over seeds and its 95% t interval (clipped to [0, 1]);
    None with one seed."""
    pooled_wilson: tuple[float, float, float]
    """Pooled success rate at the most trials (all seeds' episodes together) and its 95% Wilson interval."""

    def to_json(self) -> dict[str, Any]:
        return {
            "reward_mode": self.reward_mode,
            "seeds": self.seeds,
            "successes": {str(n): v for n, v in self.successes.items()},
            "mean_successes": {str(n): float(np.mean(v)) for n, v in self.successes.items()},
            "rate_mean_t95": None if self.rate_t is None else list(self.rate_t),
            "rate_pooled_wilson95": list(self.pooled_wilson),
        }


def summarize_modes(runs: Sequence[RunResult], trials: Sequence[int]) -> dict[str, ModeSummary]:
    """Per reward mode (in the order of ``runs``): successes per seed, t interval, pooled Wilson interval."""
    most = max(trials)
    modes: dict[str, list[RunResult]] = {}
    for run in runs:
        modes.setdefault(run.reward_mode, []).append(run)
    summaries = {}
    for mode, group in modes.items():
        successes = {n: [r.successes(n) for r in group] for n in trials}
        rates = [k / most for k in successes[most]]
        rate_t = None
        if len(rates) >= 2:
            mean, low, high = t_interval(rates)
            rate_t = (mean, max(0.0, low), min(1.0, high))
        pooled = sum(successes[most])
        total = most * len(group)
        summaries[mode] = ModeSummary(
            reward_mode=mode,
            seeds=[r.seed for r in group],
            successes=successes,
            rate_t=rate_t,
            pooled_wilson=(pooled / total, *wilson_interval(pooled, total)),
        )
    return summaries


@dataclass(frozen=True)
class ExperimentResults:
    """What :func:`write_report` needs."""

    runs: list[RunResult]
    trials: tuple[int, ...]
    eval_seed: int
    """Test seed of the per-run table."""
    best: RunResult
    """The run with the most successes at the most trials (fewest steps breaks ties)."""
    confirmation: dict[str, Any] | None
    """The best run's test on ``confirm_seed`` (another set of held-out episodes), baselines included."""
    confirm_seed: int
    settings: dict[str, Any]
    """Preset, epochs, steps per epoch, env id, obs mode of the runs."""
    command: str
    """The command line that produced the results."""
    shipped: str | None = None
    """Where the best checkpoint was copied to, or None."""
    figures: Mapping[str, str | None] | None = None
    """The confirmation test's figures (``joint_angles``, ``gif``), relative to the report folder."""


def reward_curves_figure(runs: Sequence[RunResult], path: Path) -> Path:
    """Per-epoch mean episode return and success rate per reward mode: mean over seeds, band +- 1 std.

    Modes' returns are on their own scales (the tiers pay differently); the success rate compares them.
    """
    figure = Figure(figsize=(11.0, 4.0), dpi=120)
    FigureCanvasAgg(figure)
    returns = figure.add_subplot(1, 2, 1)
    success = figure.add_subplot(1, 2, 2)
    modes: dict[str, list[RunResult]] = {}
    for run in runs:
        modes.setdefault(run.reward_mode, []).append(run)
    for color, (mode, group) in zip(_COLORS, modes.items(), strict=False):
        for axes, key in ((returns, "return_mean"), (success, "success_rate")):
            epochs, mean, std = _over_seeds(group, key)
            axes.plot(epochs, mean, color=color, label=f"{mode} ({len(group)} seeds)")
            axes.fill_between(epochs, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
    returns.set_ylabel("mean episode return")
    success.set_ylabel("training success rate")
    success.set_ylim(-0.02, 1.02)
    for axes in (returns, success):
        axes.set_xlabel("epoch")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, loc="best")
    figure.suptitle("PPO training per reward mode: mean over seeds, band ± 1 std", fontsize=10)
    figure.tight_layout()
    return _save(figure, path)


_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _over_seeds(
    group: Sequence[RunResult], key: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Epochs and the nan-aware mean and std over the runs of column ``key``."""
    length = min(len(r.rows) for r in group)
    values = np.array([[log_number(row[key]) for row in r.rows[:length]] for r in group], dtype=np.float64)
    epochs = np.arange(1, length + 1, dtype=np.float64)
    finite = np.isfinite(values)
    count = finite.sum(axis=0)
    total = np.where(finite, values, 0.0).sum(axis=0)
    mean = np.divide(total, count, out=np.full(length, np.nan), where=count > 0)
    sq = np.where(finite, (values - mean) ** 2, 0.0).sum(axis=0)
    std = np.sqrt(np.divide(sq, count, out=np.zeros(length), where=count > 0))
    return epochs, mean, std


def _rate(low_high: Sequence[float]) -> str:
    return f"[{low_high[0]:.2f}, {low_high[1]:.2f}]"


def _channels(settings: Mapping[str, Any]) -> str:
    """The networks' conv channels as a clause, where the settings record them."""
    channels = settings.get("channels")
    return f"; networks' conv channels {', '.join(map(str, channels))}" if channels else ""


def _curriculum(settings: dict[str, Any]) -> str:
    """The sentence on the start-state curriculum, or nothing for runs without one."""
    epochs = settings.get("curriculum_epochs") or 0
    if not epochs:
        return ""
    return (
        f"Not the paper's: a start-state curriculum (`--curriculum-epochs {epochs}`) started every "
        f"training episode of the first epoch with the gripper 6-14 cm above the cube, a share that fell "
        f"linearly to none at epoch {epochs + 1} and after; the test starts every episode from home. "
    )


def _formats(runs: Sequence[RunResult]) -> str:
    """The sentence on the number format of the runs' updates."""
    runs_of: dict[str, list[str]] = {}
    for run in runs:
        name = run.update_dtype or "a format not recorded"
        runs_of.setdefault(name, []).append(f"{run.reward_mode} {run.seed}")
    why = (
        "(`--ppo.precision auto`: bf16 on a CPU that runs it natively, float32 on others). A run "
        "repeats bit for bit on the same kind of CPU; on another kind (other vector units, or bf16) "
        "a seed's run takes other numbers and may learn differently."
    )
    if len(runs_of) == 1:
        return f"The networks' updates ran in {next(iter(runs_of))} in every run {why}"
    parts = "; ".join(f"{name} in {', '.join(names)}" for name, names in runs_of.items())
    return f"The networks' updates ran in {parts} {why}"


def write_report(results: ExperimentResults, report_dir: Path) -> Path:
    """Write ``README.md``, ``reward_curves.png`` and ``summary.json`` into ``report_dir``.

    Returns:
        The path of ``README.md``.
    """
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    reward_curves_figure(results.runs, report_dir / CURVES)
    modes = summarize_modes(results.runs, results.trials)
    most = max(results.trials)
    settings = results.settings
    seeds = ", ".join(str(s) for s in next(iter(modes.values())).seeds)
    columns = ", ".join(map(str, results.trials))
    lines = [
        "# The paper's comparison, reproduced: hierarchical versus sparse reward",
        "",
        "Generated by the command below; rerun it rather than editing this file.",
        "",
        f"    {results.command}",
        "",
        f"Runs: reward modes {', '.join(modes)}; seeds {seeds} each; preset `{settings['preset']}`, "
        f"{settings['epochs']} epochs x {settings['steps_per_epoch']} env steps; env `{settings['env_id']}`, "
        f"observation `{settings['obs_mode']}`{_channels(settings)}. A success is the env's `is_success` at "
        "the episode's end "
        "(for `stack/ArmGrasp-v0`: the object lifted and held, a stricter test than the paper's reach). "
        "The policy acts deterministically (the Gaussian's mean). Every run is tested on the same held-out "
        f"episodes (test seed {results.eval_seed}); the {columns} trial columns are the first episodes of "
        f"that one sequence, as the paper's test grows. {_curriculum(settings)}{_formats(results.runs)}",
        "",
        "## Grasp successes (the paper's Table 2)",
        "",
        "Mean successes over the seeds of each mode, beside the paper's numbers.",
        "",
        _mode_table(modes, results.trials),
        "",
        f"Intervals ({CONFIDENCE:.0%}): *t over seeds* is Student's t interval of the mean success rate "
        f"at {most} trials across the training seeds (one rate per seed, m - 1 degrees of freedom, clipped "
        "to [0, 1]); it carries the seed-to-seed variation of training. *Pooled Wilson* is Wilson's score "
        f"interval of all the mode's {most}-trial episodes taken together; it treats the seeds as one "
        "policy and is narrower.",
        "",
        "## Per run",
        "",
        _run_table(results.runs, results.trials),
        "",
        f"![reward curves]({CURVES})",
        "",
        "Training curves (the paper's Figure 2): per-epoch mean episode return (left; each mode on its "
        "own scale) and the training success rate (right), mean over seeds with a band of ± 1 standard "
        "deviation.",
        "",
        "## Best run",
        "",
        *_best_section(results),
        "",
        "## Findings",
        "",
        *_findings(results, modes),
        "",
    ]
    path = report_dir / REPORT
    path.write_text("\n".join(lines))
    summary = {
        "command": results.command,
        "settings": settings,
        "trials": list(results.trials),
        "eval_seed": results.eval_seed,
        "confirm_seed": results.confirm_seed,
        "modes": {name: m.to_json() for name, m in modes.items()},
        "runs": [
            {
                "reward_mode": r.reward_mode,
                "seed": r.seed,
                "run_dir": str(r.run_dir),
                "epochs": len(r.rows),
                "update_dtype": r.update_dtype,
                "table": r.evaluation["table"][r.reward_mode_key],
                "curve": run_curve(r.rows),
            }
            for r in results.runs
        ],
        "best": {
            "reward_mode": results.best.reward_mode,
            "seed": results.best.seed,
            "run_dir": str(results.best.run_dir),
        },
        "confirmation": None if results.confirmation is None else _strip_episodes(results.confirmation),
        "shipped": results.shipped,
        "paper": {
            label: dict(zip(map(str, PAPER_TRIALS), v, strict=True)) for label, v in PAPER_TABLE.items()
        },
    }
    (report_dir / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    return path


def run_curve(rows: Sequence[Mapping[str, Any]]) -> dict[str, list[float | None]]:
    """``CURVE_COLUMNS`` of a run's per-epoch rows, one list per column (None where a cell is empty)."""
    curve: dict[str, list[float | None]] = {}
    for key in CURVE_COLUMNS:
        values = (log_number(row.get(key)) for row in rows)
        curve[key] = [v if np.isfinite(v) else None for v in values]
    return curve


def _strip_episodes(data: Mapping[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in data.items() if key != "episodes"}


def _mode_table(modes: Mapping[str, ModeSummary], trials: Sequence[int]) -> str:
    most = max(trials)
    header = ["", *(f"{n} trials" for n in trials), f"rate at {most}: mean [t over seeds]", "pooled [Wilson]"]
    rows = []
    for name, m in modes.items():
        cells = [f"{np.mean(m.successes[n]):.1f}/{n}" for n in trials]
        t = "-" if m.rate_t is None else f"{m.rate_t[0]:.2f} {_rate(m.rate_t[1:])}"
        pooled = f"{m.pooled_wilson[0]:.2f} {_rate(m.pooled_wilson[1:])}"
        rows.append([f"{name} ({len(m.seeds)} seeds)", *cells, t, pooled])
    if all(n in PAPER_TRIALS for n in trials):
        for label, values in PAPER_TABLE.items():
            k = values[PAPER_TRIALS.index(most)]
            rows.append(
                [
                    label,
                    *(f"{values[PAPER_TRIALS.index(n)]}/{n}" for n in trials),
                    "-",
                    f"{k / most:.2f} {_rate(wilson_interval(k, most))}",
                ]
            )
    return markdown_table(header, rows)


def _run_table(runs: Sequence[RunResult], trials: Sequence[int]) -> str:
    most = max(trials)
    header = [
        "reward mode",
        "seed",
        *(f"{n} trials" for n in trials),
        f"Wilson ({most})",
        "mean steps (successes)",
        "last epoch: return, success",
        "train time",
    ]
    rows = []
    for r in runs:
        cell = r.cell(most)
        last = r.rows[-1] if r.rows else {}
        steps = cell["mean_steps_success"]
        minutes = log_number(last.get("time_s")) / 60.0
        rows.append(
            [
                r.reward_mode,
                str(r.seed),
                *(f"{r.successes(n)}/{n}" for n in trials),
                _rate(cell["wilson_95"]),
                "-" if steps is None else f"{steps:.1f}",
                f"{log_number(last.get('return_mean')):.2f}, {log_number(last.get('success_rate')):.2f}",
                f"{minutes:.1f} min",
            ]
        )
    return markdown_table(header, rows)


def _best_section(results: ExperimentResults) -> list[str]:
    best = results.best
    most = max(results.trials)
    how = (
        f"No run grasped in the {most} test episodes, so none is best; the first listed stands for them below"
        if best.successes(most) == 0
        else f"Chosen by the most successes in the {most} test episodes (fewest steps breaks ties)"
    )
    score = f"{best.successes(most)}/{most}"
    lines = [f"{how}: `{best.reward_mode}`, seed {best.seed} ({score}), from `{best.run_dir}`."]
    if results.shipped:
        lines.append(f"Shipped as `{results.shipped}`.")
    if results.confirmation is not None:
        data = results.confirmation
        lines += [
            "",
            f"Picking the best of several runs on the test episodes flatters it, so it was tested again on "
            f"another held-out set (test seed {results.confirm_seed}, episodes "
            f"{data['episode_seeds'][0]}..{data['episode_seeds'][1]}), beside the baselines:",
            "",
            eval_table(data),
            "",
            "Cells: successes/trials (mean steps of the successful episodes).",
        ]
        figures = results.figures or {}
        row = figures.get("row")
        by = f" ({data['labels'].get(row, row)})" if row else ""
        if figures.get("joint_angles"):
            lines += [
                "",
                f"![joint angles]({figures['joint_angles']})",
                "",
                f"Joint angles over the first successful grasp of that test{by} (the paper's Figure 4).",
            ]
        if figures.get("gif"):
            caption = "The same episode: the scene camera (left), the observation the policy acts on (right)."
            lines += ["", f"![episode]({figures['gif']})", "", caption]
        if figures.get("note"):
            lines += ["", str(figures["note"])]
    return lines


def _findings(results: ExperimentResults, modes: Mapping[str, ModeSummary]) -> list[str]:
    most = max(results.trials)
    lines = []
    hierarchical = {k: m for k, m in modes.items() if k.startswith("hierarchical")}
    best_h = max(hierarchical.values(), key=lambda m: m.pooled_wilson[0]) if hierarchical else None
    for m in modes.values():
        lines.append(
            f"- `{m.reward_mode}`: {np.mean(m.successes[most]):.1f}/{most} on average over "
            f"{len(m.seeds)} seeds (per seed {', '.join(map(str, m.successes[most]))}); pooled rate "
            f"{m.pooled_wilson[0]:.2f} "
            f"{_rate(m.pooled_wilson[1:])}."
        )
    if best_h is not None:
        best_runs = [r for r in results.runs if r.reward_mode == best_h.reward_mode]
        top = max(r.successes(most) for r in best_runs)
        mean = float(np.mean(best_h.successes[most]))
        goal = GOAL_RATE * most
        met = "met" if mean * 50 >= 49 * most - 1e-9 else "not met"
        lines.append(
            f"- Goal for the best hierarchical reading (`{best_h.reward_mode}`), at least 49/50 grasps "
            f"(rate {GOAL_RATE:.2f}, {goal:g}/{most} here): {met} on average over seeds ({mean:.1f}/{most}); "
            f"its best run scored {top}/{most}."
        )
        if results.confirmation is not None and results.best.reward_mode.startswith("hierarchical"):
            c = results.confirmation
            lines.append(f"  The chosen run on the confirmation episodes: {c['successes']}/{c['trials']}.")
    sparse = modes.get("sparse")
    if sparse is not None and best_h is not None:
        rate, low, high = sparse.pooled_wilson[0], best_h.pooled_wilson[1], best_h.pooled_wilson[2]
        sparse_low, sparse_high = sparse.pooled_wilson[1], sparse.pooled_wilson[2]
        both = (
            f"sparse {rate:.2f} {_rate(sparse.pooled_wilson[1:])} against `{best_h.reward_mode}` "
            f"{best_h.pooled_wilson[0]:.2f} {_rate(best_h.pooled_wilson[1:])}"
        )
        # "Better" needs the seeds to agree too: the pooled interval counts every test episode as
        # independent, but the runs being compared are the seeds' (one lucky seed is not a reward).
        t_s, t_h = sparse.rate_t, best_h.rate_t
        seeds_apart = t_s is None or t_h is None or t_s[1] > t_h[2] or t_s[2] < t_h[1]
        if rate == 0.0 and best_h.pooled_wilson[0] == 0.0:
            lines.append("- Neither the hierarchical nor the sparse reward grasped in any test episode.")
        elif sparse_low > high and seeds_apart:
            lines.append(f"- The sparse reward learns better here: {both}.")
        elif low <= rate <= high:
            lines.append(
                f"- The sparse reward learns as well here: its pooled rate {rate:.2f} lies within the "
                f"{CONFIDENCE:.0%} interval of `{best_h.reward_mode}` ({_rate(best_h.pooled_wilson[1:])})."
            )
        elif sparse_high < low and seeds_apart:
            lines.append(f"- The hierarchical reward learns better here: {both}.")
        elif sparse_low > high or sparse_high < low:
            assert t_s is not None and t_h is not None  # seeds_apart is True without them
            lines.append(
                f"- The two rewards are not separated here: {both}, but over seeds (t) sparse "
                f"{t_s[0]:.2f} {_rate(t_s[1:])} against {t_h[0]:.2f} {_rate(t_h[1:])}: the runs differ "
                "more from seed to seed than their test episodes show."
            )
        else:
            lines.append(
                f"- The two rewards are not separated here: {both}; the {CONFIDENCE:.0%} intervals overlap."
            )
    return lines
