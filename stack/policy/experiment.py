"""The paper's comparison, reproduced in one command: ``python -m stack.policy.experiment --help``.

1. Train: one run of ``python -m stack.policy.train`` per (reward mode, seed), ``--jobs`` at a time,
   each in ``out_dir/<mode>-seed<seed>/`` with its log in ``train.log``. Resumable: a run whose
   checkpoint holds every epoch is skipped, one that was killed continues with ``--resume`` (the
   trainer's resume gives the same result as an unbroken run).
2. Test: every run on the same held-out episodes (``eval_seed``, the paper's 10/30/50 trials),
   cached in the run's ``eval.json`` while its checkpoint is unchanged.
3. Pick the run with the most successes and test it again on other held-out episodes
   (``confirm_seed``) beside the random and scripted baselines, with Figure 4 and the GIF; cached
   in the run's ``confirm.json`` while its checkpoint, the test and the figures are unchanged.
4. Report: ``report_dir/README.md`` (tables beside the paper's, 95% intervals, findings),
   ``reward_curves.png`` (Figure 2), ``summary.json``; with ``--ship`` the best checkpoint is
   copied to ``stack/policy/shipped/policy.pt``.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from stack import cli
from stack.policy.checkpoint import (
    check_compatible,
    checkpoint_config,
    load_checkpoint,
    load_policy,
    recorded_update_dtype,
)
from stack.policy.config import ObsMode, PresetName, RewardMode, get_preset
from stack.policy.evaluate import SHIPPED_CHECKPOINT, EvalConfig, evaluate
from stack.policy.exceptions import InvalidConfig, PolicyError
from stack.policy.report import PAPER_TRIALS, ExperimentResults, RunResult, write_report
from stack.policy.train import CHECKPOINT, LOG_CSV, parse_args

MAX_SHIPPED_BYTES = 10 * 1024 * 1024
"""Largest checkpoint that ``--ship`` copies into the package [bytes]."""
TRAIN_LOG = "train.log"
EVAL_JSON = "eval.json"
CONFIRM_JSON = "confirm.json"
FIGURES = ("joint_angles", "gif")
"""Keys of an evaluation's ``figures`` that name written files (``note`` says why one is missing)."""


class ExperimentError(PolicyError):
    """A training run of the experiment failed; the message names the runs and their logs."""


@dataclass(frozen=True)
class ExperimentConfig:
    """Which runs to train, how to test them, where to write the report."""

    reward_modes: tuple[RewardMode, ...] = ("hierarchical", "hierarchical_once", "sparse")
    """Reward modes to compare: the paper's tiers paid per step and once per episode, and the sparse one."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds of every mode (at least two for the t interval across seeds)."""
    preset: PresetName = "paper"
    """Training preset of every run (``paper``: 50 epochs x 4000 steps, the paper's PPO settings)."""
    epochs: int | None = None
    """Epochs per run; None keeps the preset's (a smaller value makes a quick smoke run)."""
    steps_per_epoch: int | None = None
    """Env steps per epoch; None keeps the preset's."""
    num_envs: int | None = None
    """Vector envs per run; None keeps the preset's."""
    curriculum_epochs: int | None = None
    """Epochs of the start-state curriculum (``TrainConfig.curriculum_epochs``); None keeps the
    preset's (none: every episode from home, as in the paper)."""
    env_id: str | None = None
    """Gymnasium id of the task; None keeps the preset's (``stack/ArmGrasp-v0``)."""
    obs_mode: ObsMode | None = None
    """Observation mode; None keeps the preset's."""
    channels: tuple[int, int, int] | None = None
    """Output channels of the networks' three conv layers; None keeps the preset's
    (``NetworkConfig.channels``)."""
    out_dir: Path = Path("runs/experiment")
    """Folder of the runs, one sub-folder per (mode, seed)."""
    report_dir: Path | None = None
    """Folder of the report: README.md, reward_curves.png, summary.json, the best run's figures;
    default ``out_dir/report`` (the published ones: ``--report-dir docs/results/...``)."""
    jobs: int = 1
    """Training runs at a time (each a process); the runs share the machine's cores."""
    torch_threads: int | None = None
    """Torch threads per run; None divides the machine's cores among the ``jobs`` runs."""
    tensorboard: bool = True
    """Let the runs write TensorBoard event files."""
    eval_trials: tuple[int, ...] = PAPER_TRIALS
    """Trial counts of the test (the paper's 10, 30, 50)."""
    eval_seed: int = 0
    """Test seed of the per-run table (held-out episodes, see ``stack.policy.evaluate``)."""
    confirm_seed: int = 1
    """Test seed of the best run's second test, on episodes the choice did not see."""
    baselines: bool = True
    """Test the random and scripted baselines beside the best run."""
    ship: bool = False
    """Copy the best run's checkpoint to ``ship_path`` (refused above 10 MB)."""
    ship_path: Path = SHIPPED_CHECKPOINT
    """Where ``--ship`` puts the checkpoint; ``python -m stack.policy.evaluate`` loads it by default."""
    progress: bool = True
    """Progress bars (epochs of all runs, then episodes) on stderr."""
    poll_s: float = 2.0
    """Interval at which the training processes are checked [s]."""

    def __post_init__(self) -> None:
        problems = []
        if not self.reward_modes or len(set(self.reward_modes)) != len(self.reward_modes):
            problems.append(f"reward_modes = {self.reward_modes!r} (one or more, no repeats)")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            problems.append(f"seeds = {self.seeds!r} (one or more, no repeats)")
        if self.eval_seed == self.confirm_seed:
            problems.append(
                f"confirm_seed = eval_seed = {self.eval_seed} (the second test needs other episodes)"
            )
        if self.channels is not None:
            try:  # NetworkConfig's own check of the channels
                dataclasses.replace(get_preset(self.preset).net, channels=self.channels)
            except InvalidConfig as error:
                problems.append(f"channels: {error}")
        for name in ("epochs", "steps_per_epoch", "num_envs", "torch_threads"):
            value = getattr(self, name)
            if value is not None and value < 1:
                problems.append(f"{name} = {value} (>= 1)")
        if self.curriculum_epochs is not None and self.curriculum_epochs < 0:
            problems.append(f"curriculum_epochs = {self.curriculum_epochs} (>= 0)")
        if self.jobs < 1 or self.poll_s <= 0:
            problems.append(f"jobs = {self.jobs} (>= 1), poll_s = {self.poll_s} (> 0)")
        if problems:
            raise InvalidConfig(f"ExperimentConfig: {'; '.join(problems)}")

    @property
    def total_epochs(self) -> int:
        """Epochs every run trains."""
        return self.epochs or get_preset(self.preset).epochs

    @property
    def report_path(self) -> Path:
        """Where the report goes: ``report_dir``, else beside the runs (a smoke run leaves docs/ alone)."""
        return Path(self.report_dir) if self.report_dir is not None else Path(self.out_dir) / "report"

    @property
    def threads(self) -> int:
        """Torch threads per run."""
        return self.torch_threads or max(1, (os.cpu_count() or 1) // self.jobs)

    def settings(self) -> dict[str, Any]:
        """The training settings the runs share, with the preset's values filled in."""
        preset = get_preset(self.preset)
        return {
            "preset": self.preset,
            "epochs": self.total_epochs,
            "steps_per_epoch": self.steps_per_epoch or preset.steps_per_epoch,
            "num_envs": self.num_envs or preset.num_envs,
            "env_id": self.env_id or preset.env_id,
            "obs_mode": self.obs_mode or preset.obs_mode,
            "curriculum_epochs": preset.curriculum_epochs
            if self.curriculum_epochs is None
            else self.curriculum_epochs,
            "channels": list(self.channels or preset.net.channels),
        }


@dataclass(frozen=True)
class RunSpec:
    """One training run of the experiment."""

    reward_mode: str
    seed: int
    run_dir: Path

    @property
    def checkpoint(self) -> Path:
        return self.run_dir / CHECKPOINT

    def train_command(self, config: ExperimentConfig, resume: bool, threads: int | None = None) -> list[str]:
        """The ``python -m stack.policy.train`` command line of this run.

        ``threads``: its torch threads, by default ``config.threads``.
        """
        command = [
            sys.executable,
            "-m",
            "stack.policy.train",
            "--preset",
            config.preset,
            "--reward-mode",
            self.reward_mode,
            "--seed",
            str(self.seed),
            "--out-dir",
            str(self.run_dir),
            "--torch-threads",
            str(threads or config.threads),
            "--no-progress",
            "--tensorboard" if config.tensorboard else "--no-tensorboard",
        ]
        options = {
            "--epochs": config.epochs,
            "--steps-per-epoch": config.steps_per_epoch,
            "--num-envs": config.num_envs,
            "--env-id": config.env_id,
            "--obs-mode": config.obs_mode,
            "--curriculum-epochs": config.curriculum_epochs,
        }
        for flag, value in options.items():
            if value is not None:
                command += [flag, str(value)]
        if config.channels is not None:
            command += ["--net.channels", *map(str, config.channels)]
        return [*command, "--resume"] if resume else command


def plan_runs(config: ExperimentConfig) -> list[RunSpec]:
    """Every (mode, seed) run, modes outermost, in ``out_dir/<mode>-seed<seed>``."""
    return [
        RunSpec(mode, seed, Path(config.out_dir) / f"{mode}-seed{seed}")
        for mode in config.reward_modes
        for seed in config.seeds
    ]


def kept_checkpoint(spec: RunSpec) -> dict[str, Any] | None:
    """The run's checkpoint from an earlier call, or None.

    Raises:
        CheckpointError: the checkpoint is damaged (the message says how to recover).
    """
    return load_checkpoint(spec.checkpoint) if spec.checkpoint.exists() else None


def epochs_done(spec: RunSpec) -> int:
    """Epochs in the run's checkpoint; 0 without one (raises as :func:`kept_checkpoint`)."""
    payload = kept_checkpoint(spec)
    return int(payload["epoch"]) if payload is not None else 0


def _logged_epochs(spec: RunSpec) -> int:
    """Rows in the run's ``progress.csv`` (cheap, for the progress bar)."""
    try:
        with open(spec.run_dir / LOG_CSV) as file:
            return max(0, sum(1 for _ in file) - 1)
    except OSError:
        return 0


def train_runs(config: ExperimentConfig, specs: Sequence[RunSpec]) -> None:
    """Train every run that is not finished, ``config.jobs`` at a time, resuming killed ones.

    Raises:
        ExperimentError: one or more runs failed (after the others finished), naming their logs.
    """
    total = config.total_epochs
    todo: list[tuple[RunSpec, bool, int | None]] = []
    for spec in specs:
        payload = kept_checkpoint(spec)
        done = int(payload["epoch"]) if payload is not None else 0
        if done > total:
            raise ExperimentError(
                f"{spec.checkpoint} holds {done} epochs, more than the {total} asked for; pass --epochs "
                f"{done} or another --out-dir"
            )
        if payload is not None:
            # A run kept from an earlier call must be the run this call asks for (a finished one
            # would otherwise be reported under settings it never trained with). Its threads may
            # differ: --jobs sets them, and a finished run's numbers no longer depend on them.
            wanted = parse_args(spec.train_command(config, resume=True)[3:])
            check_compatible(payload, wanted, spec.checkpoint, ("torch_threads",))
        if done < total:
            # A killed run goes on with the threads it began with: they change its numbers.
            threads = checkpoint_config(payload).torch_threads if payload is not None else None
            todo.append((spec, done > 0, threads))
    bar = tqdm(
        total=total * len(specs),
        initial=total * (len(specs) - len(todo)) + sum(_logged_epochs(s) for s, _, _ in todo),
        unit="epoch",
        desc="training",
        disable=not config.progress,
        file=sys.stderr,
    )
    running: dict[subprocess.Popen[bytes], RunSpec] = {}
    failures: list[str] = []
    try:
        while todo or running:
            while todo and len(running) < config.jobs:
                spec, resume, threads = todo.pop(0)
                spec.run_dir.mkdir(parents=True, exist_ok=True)
                with open(spec.run_dir / TRAIN_LOG, "ab") as log:
                    process = subprocess.Popen(
                        spec.train_command(config, resume, threads), stdout=log, stderr=subprocess.STDOUT
                    )
                running[process] = spec
            time.sleep(config.poll_s if running else 0.0)
            for process in [p for p in running if p.poll() is not None]:
                spec = running.pop(process)
                if process.returncode != 0 or epochs_done(spec) != total:
                    failures.append(_failure(spec, process.returncode))
            logged = total * (len(specs) - len(todo) - len(running)) + sum(
                _logged_epochs(s) for s in [*running.values(), *(s for s, _, _ in todo)]
            )
            if logged > bar.n:
                bar.update(logged - bar.n)
    finally:
        for process in running:
            process.terminate()
        for process in running:
            process.wait()
        bar.close()
    if failures:
        raise ExperimentError(
            "training failed: " + " | ".join(failures) + ". Fix the cause and rerun the same command: "
            "finished runs are kept, interrupted ones resume"
        )


def _failure(spec: RunSpec, returncode: int) -> str:
    log = spec.run_dir / TRAIN_LOG
    try:
        tail = " / ".join(log.read_text(errors="replace").strip().splitlines()[-3:])
    except OSError:
        tail = "(no log)"
    return f"{spec.reward_mode} seed {spec.seed} exited with {returncode}; {log} ends: {tail}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _cached(cache: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """What ``cache`` holds under ``key``; None if it is absent, unreadable or for another key."""
    try:
        stored = json.loads(cache.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(stored, dict) or stored.get("key") != key or "evaluation" not in stored:
        return None
    return stored


def _store(cache: Path, stored: dict[str, Any]) -> None:
    tmp = cache.with_name(f".{cache.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(stored, indent=2) + "\n")
    os.replace(tmp, cache)


def _cached_test(
    cache: Path,
    test: EvalConfig,
    key: dict[str, Any],
    outputs: Callable[[dict[str, Any]], dict[str, str | None]] | None = None,
) -> dict[str, Any]:
    """``evaluate(test)``'s JSON object, from ``cache`` while ``key`` holds; else tested and stored.

    ``outputs``: the hashes of the files a test wrote (from its JSON object); a stored test is used
    only while they are the same.
    """
    stored = _cached(cache, key)
    if stored is not None and (
        outputs is None or stored.get("output_sha256") == outputs(stored["evaluation"])
    ):
        return dict(stored["evaluation"])
    data = evaluate(test).to_json()
    record = {"key": key, "evaluation": data}
    if outputs is not None:
        record["output_sha256"] = outputs(data)
    _store(cache, record)
    return data


def evaluate_run(config: ExperimentConfig, spec: RunSpec) -> dict[str, Any]:
    """The run's test on ``config.eval_seed`` (JSON object), from its ``eval.json`` when still valid."""
    key = {
        "checkpoint_sha256": _sha256(spec.checkpoint),
        "trials": list(config.eval_trials),
        "seed": config.eval_seed,
    }
    test = EvalConfig(
        checkpoint=spec.checkpoint,
        trials=config.eval_trials,
        seed=config.eval_seed,
        out=None,
        figures=False,
        progress=config.progress,
    )
    return _cached_test(spec.run_dir / EVAL_JSON, test, key)


def _output_hashes(figures: dict[str, Any], report_dir: Path) -> dict[str, str | None]:
    """sha256 of each file the test wrote into the report folder; None for one missing on disk.

    The files: its ``eval.json`` and the figures it wrote (``joint_angles``, ``gif``).
    """
    paths = {name: Path(path) for name, path in figures.items() if name in FIGURES and path}
    paths[EVAL_JSON] = report_dir / EVAL_JSON
    return {name: (_sha256(path) if path.is_file() else None) for name, path in paths.items()}


def confirm_best(config: ExperimentConfig, best: RunResult) -> dict[str, Any]:
    """The best run's second test (``config.confirm_seed``, baselines, figures in the report folder).

    From the run's ``confirm.json`` while the checkpoint, the test's settings, the report folder and
    the files the test wrote there (``eval.json``, the figures) are unchanged; a rerun of a finished
    experiment tests nothing again.
    """
    checkpoint = best.run_dir / CHECKPOINT
    report_dir = config.report_path
    key = {
        "checkpoint_sha256": _sha256(checkpoint),
        "trials": list(config.eval_trials),
        "seed": config.confirm_seed,
        "baselines": config.baselines,
        "report_dir": str(report_dir.resolve()),
    }
    test = EvalConfig(
        checkpoint=checkpoint,
        trials=config.eval_trials,
        seed=config.confirm_seed,
        baselines=config.baselines,
        out=report_dir,
        figures=True,
        progress=config.progress,
    )
    return _cached_test(
        best.run_dir / CONFIRM_JSON, test, key, lambda data: _output_hashes(data["figures"], report_dir)
    )


def read_log(spec: RunSpec) -> list[dict[str, Any]]:
    """The run's ``progress.csv`` rows."""
    with open(spec.run_dir / LOG_CSV, newline="") as file:
        return list(csv.DictReader(file))


def pick_best(runs: Sequence[RunResult], trials: int) -> RunResult:
    """The run with the most successes in ``trials`` test episodes; fewer mean steps breaks ties."""

    def score(run: RunResult) -> tuple[int, float]:
        steps = run.cell(trials)["mean_steps_success"]
        return run.successes(trials), -(steps if steps is not None else float("inf"))

    return max(runs, key=score)


def ship_checkpoint(source: Path, target: Path, provenance: dict[str, Any]) -> Path:
    """Copy ``source`` to ``target`` atomically, check that it loads, and write ``target.json`` beside it.

    Raises:
        ExperimentError: the checkpoint is larger than ``MAX_SHIPPED_BYTES``.
        CheckpointError: the copy does not load as a policy.
    """
    size = Path(source).stat().st_size
    if size > MAX_SHIPPED_BYTES:
        raise ExperimentError(
            f"{source} is {size / 2**20:.1f} MB, over the {MAX_SHIPPED_BYTES / 2**20:.0f} MB allowed for the "
            "shipped policy; train smaller networks (--net.* options) or ship by hand"
        )
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    shutil.copyfile(source, tmp)
    os.replace(tmp, target)
    load_policy(target)
    target.with_suffix(".json").write_text(json.dumps(provenance, indent=2) + "\n")
    return target


def run_experiment(config: ExperimentConfig, command: str = "python -m stack.policy.experiment") -> Path:
    """Train, test, report and (with ``config.ship``) ship; returns the report's path.

    Args:
        config: the experiment.
        command: the command line to quote in the report.

    Raises:
        ExperimentError: a training run failed.
        CheckpointError: a checkpoint is damaged.
    """
    specs = plan_runs(config)
    train_runs(config, specs)
    runs = [
        RunResult(
            s.reward_mode,
            s.seed,
            s.run_dir,
            read_log(s),
            evaluate_run(config, s),
            recorded_update_dtype(load_checkpoint(s.checkpoint), s.checkpoint),
        )
        for s in specs
    ]
    most = max(config.eval_trials)
    best = pick_best(runs, most)
    report_dir = config.report_path
    confirmation = confirm_best(config, best)
    # The report sits beside the figures: link them by file name.
    figures = {
        key: (Path(value).name if value and key in FIGURES else value)
        for key, value in confirmation["figures"].items()
    }
    shipped = None
    if config.ship:
        provenance = {
            "source": str(best.run_dir / CHECKPOINT),
            "reward_mode": best.reward_mode,
            "seed": best.seed,
            "test": best.cell(most),
            "confirmation": {k: v for k, v in confirmation.items() if k != "episodes"},
            "settings": config.settings(),
            "command": command,
        }
        shipped_path = ship_checkpoint(best.run_dir / CHECKPOINT, config.ship_path, provenance)
        shipped = os.path.relpath(shipped_path)  # the report names it as a reader of the repo sees it
    results = ExperimentResults(
        runs=runs,
        trials=config.eval_trials,
        eval_seed=config.eval_seed,
        best=best,
        confirmation=confirmation,
        confirm_seed=config.confirm_seed,
        settings=config.settings(),
        command=command,
        shipped=shipped,
        figures=figures,
    )
    return write_report(results, report_dir)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m stack.policy.experiment``; returns the exit status."""
    import tyro

    args = list(sys.argv[1:] if argv is None else argv)
    config = tyro.cli(
        ExperimentConfig,
        args=args,
        prog="python -m stack.policy.experiment",
        description=(
            "Train every (reward mode, seed) run with the paper's schedule, test each on held-out "
            "episodes, and write the report under --report-dir; --ship copies the best checkpoint into "
            "the package. Rerunning the same command resumes: finished runs and tests are kept."
        ),
    )
    command = shlex.join(["python", "-m", "stack.policy.experiment", *args])
    # SIGTERM as Ctrl-C: the runs' trainers are stopped with it, not left training on their own.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        report = run_experiment(config, command)
    except PolicyError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; the same command resumes: finished runs and tests are kept", file=sys.stderr)
        return 130
    summary = json.loads((report.parent / "summary.json").read_text())
    print(f"report: {report}")
    for mode, data in summary["modes"].items():
        means = ", ".join(f"{v:.1f}/{n}" for n, v in data["mean_successes"].items())
        print(f"{mode}: {means} (mean successes over seeds {data['seeds']})")
    if summary["shipped"]:
        print(f"shipped: {summary['shipped']}")
    return 0


if __name__ == "__main__":
    cli.run(main)
