"""Learning, beside throughput: Stable-Baselines3's PPO trained on the task over seeds, then given this
stack's grasp test.

``bench/train.py`` times SB3's PPO (``CnnPolicy``, its defaults) against this trainer; this script
asks what SB3 learns in the same budget. Per seed: SB3's PPO with its defaults on training's env
(``stack/ArmGrasp-v0``, the tiers paid once, ``--num-envs`` envs in a ``SubprocVecEnv``) for the
paper's 200,000 env steps, then ``stack.policy.evaluate``'s held-out episodes (test seed 0, 10, 30
and 50 trials, the policy's mean action): the test every report under ``docs/results`` uses.

Each seed's model is kept (``<out-dir>/seed<S>/model.zip`` and ``training.json``); a seed found
there is tested again without training, so an interrupted sweep goes on where it stopped (a seed cut
off in training starts again: SB3 keeps no state to resume from mid-run); ``--extend`` takes the
seeds of an earlier report as they are, so that seeds can be added to it where its models are gone.
Each seed keeps the command that trained it (in its training log) and the one that tested it; the
report names both wherever they are not its own command.
The table sets SB3 beside this trainer's reports on the same test and reward (``--ours``:
experiments' ``summary.json``), and ``--report-dir`` writes it as a markdown report with the
training curves (this trainer's from the first report: the curves its summary keeps, else its runs'
``progress.csv`` files where they are at hand; this report's summary keeps them too, so a report
extended later draws them).

    python bench/sb3_learning.py --seeds 0 1 2                       # table
    python bench/sb3_learning.py --seeds 0 1 2 --json                # one JSON object
    python bench/sb3_learning.py --seeds 0 1 2 --report-dir docs/results/sb3
    python bench/sb3_learning.py --seeds 0 1 2 --extend docs/results/sb3/summary.json \\
        --report-dir docs/results/sb3                                # add seed 2 to the report
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray
from tqdm import tqdm

# Runnable as `python bench/sb3_learning.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stack.policy.config import NetworkConfig, TrainConfig
from stack.policy.evaluate import EvalConfig, evaluate
from stack.policy.plots import log_number
from stack.policy.report import PAPER_TABLE, PAPER_TRIALS, RunResult, markdown_table, summarize_modes
from stack.policy.rewards import REWARDS
from stack.policy.train import make_env_factory

PAPER_STEPS = 50 * 4000
"""The paper's schedule: 50 epochs of 4000 env steps."""
OURS = (
    Path("docs/results/paper-preset-float32/summary.json"),
    Path("docs/results/summary.json"),
    Path("docs/results/curriculum-float32/summary.json"),
)
"""This trainer's float32 reports on the same test: the paper's preset, ``minibatch``, the curriculum."""
TRAINING = "training.json"
MODEL = "model.zip"
ROW = "sb3"
"""Name of SB3's row in the grasp test."""
FIGURE_COLUMNS = ("epoch", "success_rate")
"""What the figure draws of each run of this trainer, per epoch (and the summary keeps)."""


def train_seed(
    seed: int,
    run_dir: Path,
    reward_mode: str,
    steps: int,
    num_envs: int,
    threads: int,
    progress: bool,
    command: str,
) -> dict[str, Any]:
    """Train SB3's PPO for ``steps`` env steps (whole rollouts of 2048 per env); save model and log.

    Returns the log: the ``command`` that trained it, wall time, steps/s, and per rollout the env
    steps so far and the grasp rate and mean return of the episodes that ended in it.
    """
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import SubprocVecEnv

    class Curve(BaseCallback):
        """Per rollout: the episodes that ended in it (the env's ``is_success`` and return)."""

        def __init__(self, bar: tqdm) -> None:
            super().__init__()
            self.bar = bar
            self.rows: list[dict[str, float]] = []
            self.successes: list[bool] = []
            self.returns: list[float] = []
            self.running = np.zeros(num_envs)

        def _on_step(self) -> bool:
            self.running += self.locals["rewards"]
            for env, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"], strict=True)):
                if done:
                    self.successes.append(bool(info.get("is_success", False)))
                    self.returns.append(float(self.running[env]))
                    self.running[env] = 0.0
            self.bar.update(num_envs)
            return True

        def _on_rollout_end(self) -> None:
            done = len(self.successes)
            self.rows.append(
                {
                    "steps": int(self.num_timesteps),
                    "episodes": done,
                    "success_rate": statistics.mean(self.successes) if done else math.nan,
                    "return_mean": statistics.mean(self.returns) if done else math.nan,
                }
            )
            self.bar.set_postfix(success=f"{self.rows[-1]['success_rate']:.2f}")
            self.successes, self.returns = [], []

    torch.set_num_threads(threads)
    task = dataclasses.replace(TrainConfig(), reward_mode=reward_mode)  # type: ignore[arg-type]
    make_env = make_env_factory(task)
    env = SubprocVecEnv([make_env] * num_envs) if num_envs > 1 else make_env()
    model = SB3PPO("CnnPolicy", env, seed=seed, device="cpu", verbose=0)
    with tqdm(
        total=steps, desc=f"SB3 seed {seed}", unit="step", disable=not progress, file=sys.stderr
    ) as bar:
        curve = Curve(bar)
        start = time.perf_counter()
        model.learn(total_timesteps=steps, callback=curve)
        wall = time.perf_counter() - start
    env.close()
    run_dir.mkdir(parents=True, exist_ok=True)
    model.save(run_dir / MODEL)
    log = {
        "seed": seed,
        "reward_mode": reward_mode,
        "num_envs": num_envs,
        "threads": threads,
        "steps": int(model.num_timesteps),
        "wall_s": wall,
        "steps_per_s": model.num_timesteps / wall,
        "rollouts": curve.rows,
        "sb3_version": _sb3_version(),
        "command": command,
    }
    _write_json(run_dir / TRAINING, log)  # last: its presence marks the seed as trained
    return log


def test_seed(
    run_dir: Path, reward_mode: str, trials: Sequence[int], test_seed: int, progress: bool
) -> dict[str, Any]:
    """``stack.policy.evaluate``'s grasp test of the saved model: its mean action on each image."""
    from stable_baselines3 import PPO as SB3PPO

    model = SB3PPO.load(run_dir / MODEL, device="cpu")

    def controller(obs: NDArray[np.uint8], info: Mapping[str, Any]) -> NDArray[np.floating[Any]]:
        action, _ = model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float64)

    config = EvalConfig(
        trials=tuple(trials),
        seed=test_seed,
        policy=False,
        baselines=True,
        reward_mode=reward_mode,  # type: ignore[arg-type]
        out=None,
        progress=progress,
    )
    report = evaluate(config, baselines={ROW: lambda env, seed: controller})
    return {str(n): report.summary(ROW, n).to_json() for n in trials}


def earlier_report(summary_path: Path, settings: Mapping[str, Any]) -> dict[str, Any]:
    """An earlier report (its ``summary.json``) made with ``settings``; each of its runs records the
    command that tested it (``tested_by``) and its training log the one that trained it (``command``,
    None where the log does not say).

    Raises:
        ValueError: the file is missing or not such a report, or one of its settings differs (named).
    """
    try:
        report = json.loads(summary_path.read_text())
        runs = report["runs"]
        if not all("rollouts" in run["training"] and "test" in run and "seed" in run for run in runs):
            raise KeyError("a run without its seed, training log or test")
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(
            f"--extend {summary_path}: not a summary.json written by this script's --report-dir ({error!r})"
        ) from None
    differ = [
        f"{key} {report.get(key)!r} there, {value!r} here"
        for key, value in settings.items()
        if report.get(key) != value
    ]
    if differ:
        raise ValueError(
            f"--extend {summary_path}: its seeds ran with other settings ({'; '.join(differ)}); give "
            "the same options, or leave --extend out and train every seed"
        )
    for run in runs:
        # Runs of reports written before ``tested_by`` name the command in ``command``.
        run.setdefault("tested_by", run.pop("command", None) or report.get("command"))
        run["training"].setdefault("command", None)
    return report


def run_curves(summary: Mapping[str, Any]) -> list[list[dict[str, float]]]:
    """Epoch and training grasp rate per epoch of each of an experiment's runs: from the summary's
    ``curve`` where it keeps one (reports since it did), else from the run's log where it is at hand."""
    curves = []
    for run in summary["runs"]:
        log = Path(run["run_dir"]) / "progress.csv"
        if "curve" in run:
            rates = run["curve"]["success_rate"]
            curves.append([{"epoch": i, "success_rate": log_number(v)} for i, v in enumerate(rates, 1)])
        elif log.is_file():
            with log.open(newline="") as f:
                rows = csv.DictReader(f)
                curves.append([{k: log_number(row.get(k)) for k in FIGURE_COLUMNS} for row in rows])
    return curves


def earlier_curves(report: Mapping[str, Any], curves_of: str | None) -> list[list[dict[str, float]]]:
    """The curves of this trainer that an earlier report kept, where it drew them from ``curves_of``
    (the same ``--ours`` summary); none otherwise."""
    if report.get("ours_curves_of") != curves_of:
        return []
    return [
        [{k: log_number(row.get(k)) for k in FIGURE_COLUMNS} for row in rows]
        for rows in report.get("ours_curves", [])
    ]


def curves_figure(
    sb3: Sequence[dict[str, Any]],
    ours: Sequence[Sequence[dict[str, float]]],
    steps_per_epoch: int,
    path: Path,
) -> Path:
    """Training grasp rate against env steps: each SB3 seed per rollout, each run of ours per epoch."""
    figure = Figure(figsize=(7.5, 4.0), dpi=120)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    for i, log in enumerate(sb3):
        rows = log["rollouts"]
        axes.plot(
            [r["steps"] for r in rows],
            [log_number(r["success_rate"]) for r in rows],
            color="tab:orange",
            alpha=0.9,
            label="SB3 PPO CnnPolicy" if i == 0 else None,
        )
    for i, rows in enumerate(ours):
        axes.plot(
            [r["epoch"] * steps_per_epoch for r in rows],
            [r["success_rate"] for r in rows],
            color="tab:blue",
            alpha=0.9,
            label="this trainer (paper preset)" if i == 0 else None,
        )
    axes.set_xlabel("env steps")
    axes.set_ylabel("training grasp rate")
    axes.set_ylim(-0.02, 1.02)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8, loc="best")
    figure.suptitle("Training grasp rate per seed (one line a seed)", fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    figure.savefig(tmp)
    os.replace(tmp, path)
    return path


def summarize(results: Sequence[dict[str, Any]], reward_mode: str, trials: Sequence[int]) -> dict[str, Any]:
    """The seeds' summary as the experiment reports write it (``ModeSummary.to_json``): successes per
    seed, their mean, the rate at the most trials with its t interval over seeds and pooled Wilson."""
    runs = [
        RunResult(reward_mode, r["seed"], Path(r["run_dir"]), [], {"row": ROW, "table": {ROW: r["test"]}})
        for r in results
    ]
    return summarize_modes(runs, trials)[reward_mode].to_json()


def write_report(
    result: dict[str, Any], ours: Sequence[dict[str, Any]], report_dir: Path, figure: Path
) -> Path:
    """``README.md`` and ``summary.json`` of the sweep under ``report_dir``."""
    trials = result["trials"]
    most = str(max(trials))
    paper = ", the paper's 50 epochs x 4000" if result["steps"] == PAPER_STEPS else ""
    lines = [
        "# Stable-Baselines3's PPO on the task, tested as this trainer's runs are",
        "",
        "Generated by the command below; rerun it rather than editing this file.",
        "",
        f"    {result['command']}",
        "",
    ]
    lines += provenance(result["runs"], result["command"])
    lines += [
        f"Stable-Baselines3 {result['sb3_version']}'s PPO, `CnnPolicy` and every default (2048 steps per "
        "env and rollout, 10 epochs of minibatches of 64, learning rate 3e-4, one NatureCNN shared by "
        "actor and critic), trained on training's env (`stack/ArmGrasp-v0`, reward "
        f"`{result['reward_mode']}`) with {result['num_envs']} envs for {result['steps']} env steps "
        f"a seed{paper} ({_rounded(result['steps'], result['num_envs'])} in SB3's whole rollouts), "
        "then tested on the "
        f"held-out episodes of test seed {result['test_seed']} with its mean action: the same test, "
        "episode for episode, as every report under `docs/results`. A success is the env's "
        "`is_success`: the cube lifted and held.",
        "",
        "## Per seed",
        "",
    ]
    header = ["seed", *(f"{n} trials" for n in trials), f"Wilson ({most})", "mean steps (successes)"]
    header += ["training grasp rate, last rollout", "train time", "steps/s"]
    rows = []
    for r in result["runs"]:
        cell = r["test"][most]
        last = log_number(r["training"]["rollouts"][-1]["success_rate"])
        steps = cell["mean_steps_success"]
        rows.append(
            [
                str(r["seed"]),
                *(f"{r['test'][str(n)]['successes']}/{n}" for n in trials),
                f"[{cell['wilson_95'][0]:.2f}, {cell['wilson_95'][1]:.2f}]",
                "-" if steps is None else f"{steps:.1f}",
                "-" if math.isnan(last) else f"{last:.2f}",
                f"{r['training']['wall_s'] / 60:.1f} min",
                f"{r['training']['steps_per_s']:.1f}",
            ]
        )
    lines += [markdown_table(header, rows), ""]
    lines += ["## Beside this trainer and the paper", ""]
    lines += [_beside_table(result, ours), ""]
    lines += [
        f"*t over seeds*: Student's t interval of the mean success rate at {most} trials across the "
        "seeds, clipped to [0, 1]; *pooled Wilson*: Wilson's interval of all the seeds' episodes "
        "together (both 95%).",
        "",
        f"![training grasp rate]({figure.name})",
        "",
        "Training grasp rate per seed against env steps: SB3 per rollout "
        f"({result['num_envs']} x 2048 steps), this trainer per epoch (4000 steps), where its runs' "
        "logs were at hand; a seed that never grasped lies on the zero line.",
        "",
        f"Machine: {result['machine']}.",
        "",
    ]
    report_dir.mkdir(parents=True, exist_ok=True)
    _write_json(report_dir / "summary.json", result)
    path = report_dir / "README.md"
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path


def provenance(runs: Sequence[Mapping[str, Any]], command: str) -> list[str]:
    """Markdown lines naming, for the runs not both trained and tested by ``command``, what did each."""
    groups: dict[tuple[str | None, str], list[str]] = {}
    for run in runs:
        tested = run.get("tested_by") or command
        groups.setdefault((run["training"].get("command"), tested), []).append(str(run["seed"]))
    lines = []
    for (trained, tested), seeds in groups.items():
        if trained == tested == command:
            continue
        which = f"Seeds {', '.join(seeds)} were" if len(seeds) > 1 else f"Seed {seeds[0]} was"
        if trained == tested:
            lines += [f"{which} trained and tested by an earlier run of", "", f"    {tested}", ""]
            continue
        if trained is None:
            lines += [f"{which} trained before (the training log names no command)"]
        else:
            lines += [f"{which} trained by", "", f"    {trained}", ""]
        if tested == command:
            lines += ["and tested by the command above.", ""]
        else:
            lines += ["and tested by an earlier run of", "", f"    {tested}", ""]
    return lines


def _beside_table(result: dict[str, Any], ours: Sequence[dict[str, Any]]) -> str:
    """SB3's mean over seeds beside ``ours`` (the same test and reward mode), and the paper's numbers."""
    trials = result["trials"]
    most = str(max(trials))
    header = [
        "",
        *(f"{n} trials" for n in trials),
        f"per seed at {most}",
        "rate: mean [t over seeds]",
        "pooled [Wilson]",
    ]

    def row(label: str, summary: Mapping[str, Any]) -> list[str]:
        t = summary["rate_mean_t95"]
        w = summary["rate_pooled_wilson95"]
        return [
            label,
            *(f"{summary['mean_successes'][str(n)]:.1f}/{n}" for n in trials),
            ", ".join(map(str, summary["successes"][most])),
            "-" if t is None else f"{t[0]:.2f} [{t[1]:.2f}, {t[2]:.2f}]",
            f"{w[0]:.2f} [{w[1]:.2f}, {w[2]:.2f}]",
        ]

    seeds = len(result["runs"])
    rows = [row(f"SB3 PPO CnnPolicy ({seeds} seeds)", result["summary"])]
    for experiment in ours:
        if experiment["trials"] != trials or experiment["eval_seed"] != result["test_seed"]:
            continue  # another test: not comparable episode for episode
        settings = experiment["settings"]
        curriculum = settings.get("curriculum_epochs", 0)
        for mode, summary in experiment["modes"].items():
            if mode != result["reward_mode"]:
                continue
            formats = {r["update_dtype"] for r in experiment["runs"] if r["reward_mode"] == mode}
            label = f"this trainer, `{settings['preset']}` preset"
            label += f", curriculum {curriculum} epochs" if curriculum else ""
            channels = settings.get("channels")
            if channels and tuple(channels) != NetworkConfig().channels:
                label += f", conv channels {', '.join(map(str, channels))}"
            label += f", {mode}, {'/'.join(sorted(formats))} updates ({len(summary['seeds'])} seeds)"
            rows.append(row(label, summary))
    for label, successes in PAPER_TABLE.items():
        cells = dict(zip((str(n) for n in PAPER_TRIALS), successes, strict=True))
        rows.append(
            [label, *(f"{cells[str(n)]}/{n}" if str(n) in cells else "-" for n in trials), "-", "-", "-"]
        )
    return markdown_table(header, rows)


def _write_json(path: Path, data: Any) -> None:
    """``data`` as JSON (NaN as null), written atomically."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(_finite(data), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _finite(data: Any) -> Any:
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: _finite(value) for key, value in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(value) for value in data]
    return data


def _rounded(steps: int, num_envs: int) -> int:
    """The env steps SB3 takes for ``steps``: whole rollouts of 2048 steps per env."""
    rollout = 2048 * num_envs
    return -(-steps // rollout) * rollout


def _cpu_name() -> str:
    """The CPU's model name and family / model numbers (which tell its kind apart), from /proc/cpuinfo."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.machine()
    fields = dict(line.split(":", 1) for line in lines if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    name = fields.get("model name", platform.machine())
    return f"{name} (family {fields.get('cpu family', '?')}, model {fields.get('model', '?')})"


def _sb3_version() -> str:
    import stable_baselines3

    return str(stable_baselines3.__version__)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)"
    )
    parser.add_argument(
        "--steps", type=int, default=PAPER_STEPS, help=f"env steps a seed (default {PAPER_STEPS})"
    )
    parser.add_argument("--num-envs", type=int, default=2, help="envs in SB3's SubprocVecEnv (default 2)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads while training (default 2)")
    parser.add_argument(
        "--reward-mode",
        choices=sorted(REWARDS),
        default=TrainConfig().reward_mode,
        help="the task's reward (default: training's)",
    )
    parser.add_argument(
        "--trials", type=int, nargs="+", default=list(PAPER_TRIALS), help="test columns (default 10 30 50)"
    )
    parser.add_argument(
        "--test-seed", type=int, default=0, help="held-out sequence of the test (default 0, the reports')"
    )
    parser.add_argument(
        "--out-dir", type=Path, default=Path("runs/sb3-learning"), help="models and training logs"
    )
    parser.add_argument("--report-dir", type=Path, help="write README.md, summary.json and the curves here")
    parser.add_argument(
        "--extend",
        type=Path,
        metavar="SUMMARY",
        help="an earlier report's summary.json: its seeds are taken from it as they are (their models "
        "need not be at hand), the others trained and tested; it must have the same settings, SB3 "
        "version and machine",
    )
    parser.add_argument(
        "--ours",
        type=Path,
        nargs="*",
        default=list(OURS),
        help="this trainer's experiment summaries (summary.json) to set beside SB3; the first one's "
        "curves (kept in it, else its runs' logs where they exist, else the --extend report's copy) "
        "are drawn (default: "
        "the float32 reports of the paper preset, minibatch and the curriculum)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()

    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print(
            "error: stable-baselines3 is not installed; `make bench` installs it (with the other peers)",
            file=sys.stderr,
        )
        return 2
    if args.steps < 1 or args.num_envs < 1 or args.threads < 1 or min(args.trials) < 1:
        parser.error("--steps, --num-envs, --threads and --trials must be >= 1")
    ours: list[dict[str, Any]] = []
    for path in args.ours:
        if not path.is_file():
            parser.error(f"--ours {path}: no such file (an experiment's summary.json)")
        ours.append(json.loads(path.read_text()))
    curves_of = str(args.ours[0]) if args.ours else None
    ours_curves = run_curves(ours[0]) if ours else []

    settings = {
        "sb3_version": _sb3_version(),
        "reward_mode": args.reward_mode,
        "steps": args.steps,
        "num_envs": args.num_envs,
        "trials": args.trials,
        "test_seed": args.test_seed,
        "machine": f"{_cpu_name()}, {os.cpu_count()} cores, {args.threads} torch threads",
    }
    earlier: dict[int, dict[str, Any]] = {}
    if args.extend is not None:
        try:
            report = earlier_report(args.extend, settings)
        except ValueError as error:
            parser.error(str(error))
        earlier = {int(run["seed"]): run for run in report["runs"]}
        ours_curves = ours_curves or earlier_curves(report, curves_of)

    log = sys.stderr if args.json else sys.stdout
    progress = not args.no_progress
    command = "python bench/sb3_learning.py " + shlex.join(sys.argv[1:])
    runs = []
    for seed in args.seeds:
        if seed in earlier:
            runs.append(earlier[seed])
            print(f"seed {seed}: from {args.extend}", file=log)
            continue
        run_dir = args.out_dir / f"seed{seed}"
        if (run_dir / TRAINING).is_file() and (run_dir / MODEL).is_file():
            training = json.loads((run_dir / TRAINING).read_text())
            training.setdefault("command", None)  # logs written before the training command was kept
            kept = {key: training[key] for key in ("steps", "num_envs", "reward_mode")}
            asked = {"steps": args.steps, "num_envs": args.num_envs, "reward_mode": args.reward_mode}
            asked_steps = {**asked, "steps": _rounded(args.steps, args.num_envs)}
            if kept != asked_steps:
                print(
                    f"error: {run_dir} holds a seed trained with {kept}, not {asked}; give another "
                    "--out-dir, or delete the folder to train it again",
                    file=sys.stderr,
                )
                return 2
            print(f"seed {seed}: trained before ({run_dir}), testing", file=log)
        else:
            training = train_seed(
                seed, run_dir, args.reward_mode, args.steps, args.num_envs, args.threads, progress, command
            )
        test = test_seed(run_dir, args.reward_mode, args.trials, args.test_seed, progress)
        runs.append(
            {"seed": seed, "run_dir": str(run_dir), "training": training, "test": test, "tested_by": command}
        )
        cells = ", ".join(f"{test[str(n)]['successes']}/{n}" for n in args.trials)
        print(
            f"seed {seed}: {cells}; {training['wall_s'] / 60:.1f} min, {training['steps_per_s']:.1f} steps/s",
            file=log,
        )

    result: dict[str, Any] = {
        "command": command,
        **settings,
        "runs": runs,
        "summary": summarize(runs, args.reward_mode, args.trials),
        "ours_curves_of": curves_of,
        "ours_curves": ours_curves,
    }
    if args.report_dir is not None:
        figure = curves_figure(
            [r["training"] for r in runs], ours_curves, 4000, args.report_dir / "training_success.png"
        )
        path = write_report(result, ours, args.report_dir, figure)
        print(f"report: {path}", file=log)
    if args.json:
        print(json.dumps(result))
    else:
        print(_beside_table(result, ours))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
