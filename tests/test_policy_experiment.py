import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from stack.policy import experiment
from stack.policy.checkpoint import load_checkpoint, load_policy
from stack.policy.config import NetworkConfig
from stack.policy.exceptions import PolicyError
from stack.policy.experiment import ExperimentConfig, RunSpec, main, plan_runs
from stack.policy.report import RunResult
from stack.policy.train import parse_args

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
ENV = "point_env:PointTarget-v0"


@pytest.fixture
def point_env_path(monkeypatch):
    """Training runs are processes: they find the point env through PYTHONPATH."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), str(ROOT)]))


def _args(
    tmp_path: Path,
    *extra: str,
    env: str = ENV,
    modes: tuple[str, ...] = ("hierarchical", "sparse"),
    seeds=("0", "1"),
) -> list[str]:
    return [
        "--env-id",
        env,
        "--reward-modes",
        *modes,
        "--seeds",
        *seeds,
        "--steps-per-epoch",
        "64",
        "--jobs",
        "2",
        "--torch-threads",
        "1",
        "--eval-trials",
        "10",
        "--no-baselines",
        "--no-tensorboard",
        "--no-progress",
        "--poll-s",
        "0.2",
        "--out-dir",
        str(tmp_path / "runs"),
        "--report-dir",
        str(tmp_path / "results"),
        *extra,
    ]


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "progress.csv", newline="") as file:
        return list(csv.DictReader(file))


def test_train_command_is_the_trainers_cli_for_the_run(tmp_path):
    config = ExperimentConfig(
        reward_modes=("sparse",),
        seeds=(4,),
        epochs=3,
        steps_per_epoch=128,
        num_envs=2,
        env_id=ENV,
        obs_mode="gray4",
        curriculum_epochs=2,
        out_dir=tmp_path,
        torch_threads=1,
        tensorboard=False,
    )
    (spec,) = plan_runs(config)
    assert config.settings()["curriculum_epochs"] == 2
    assert ExperimentConfig().settings()["curriculum_epochs"] == 0
    assert spec == RunSpec("sparse", 4, tmp_path / "sparse-seed4")
    for resume in (False, True):
        train = parse_args(spec.train_command(config, resume)[3:])
        assert (train.reward_mode, train.seed, train.epochs, train.steps_per_epoch) == ("sparse", 4, 3, 128)
        assert (train.num_envs, train.env_id, train.obs_mode, train.out_dir) == (
            2,
            ENV,
            "gray4",
            spec.run_dir,
        )
        assert (train.resume, train.progress, train.tensorboard, train.torch_threads) == (
            resume,
            False,
            False,
            1,
        )
        assert train.preset == "paper" and train.ppo.train_pi_iters == 80
        assert train.curriculum_epochs == 2
        assert train.net.channels == NetworkConfig().channels  # the preset's, not given
    smaller = dataclasses.replace(config, channels=(4, 8, 8))
    assert parse_args(spec.train_command(smaller, False)[3:]).net.channels == (4, 8, 8)
    assert smaller.settings()["channels"] == [4, 8, 8]
    assert config.settings()["channels"] == list(NetworkConfig().channels)


def test_experiment_trains_tests_reports_ships_and_resumes(tmp_path, point_env_path, capsys, monkeypatch):
    shipped = tmp_path / "shipped" / "policy.pt"
    assert main(_args(tmp_path, "--epochs", "1", "--ship", "--ship-path", str(shipped))) == 0
    runs = sorted((tmp_path / "runs").iterdir())
    assert [r.name for r in runs] == [
        "hierarchical-seed0",
        "hierarchical-seed1",
        "sparse-seed0",
        "sparse-seed1",
    ]
    for run in runs:
        assert len(_rows(run)) == 1
        assert json.loads((run / "eval.json").read_text())["evaluation"]["trials"] == 10

    results = tmp_path / "results"
    report = (results / "README.md").read_text()
    for mode in ("hierarchical", "sparse"):
        assert f"| {mode} (2 seeds) " in report
        for seed in (0, 1):
            assert f"| {mode:<12} | {seed}    |" in report
    assert "| paper: improved PPO" in report and "9/10" in report
    assert "![reward curves](reward_curves.png)" in report
    assert (results / "reward_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((results / "summary.json").read_text())
    assert set(summary["modes"]) == {"hierarchical", "sparse"}
    best = summary["best"]
    best_cell = next(r for r in summary["runs"] if r["run_dir"] == best["run_dir"])["table"]["10"]
    assert best_cell["successes"] == max(r["table"]["10"]["successes"] for r in summary["runs"])
    assert summary["confirmation"]["seed"] == 1
    for mode, data in summary["modes"].items():
        per_seed = [r["table"]["10"]["successes"] for r in summary["runs"] if r["reward_mode"] == mode]
        assert data["successes"]["10"] == per_seed

    assert load_policy(shipped) is not None
    assert (
        load_checkpoint(shipped)["model"].keys()
        == load_checkpoint(Path(best["run_dir"]) / "checkpoint.pt")["model"].keys()
    )
    provenance = json.loads(shipped.with_suffix(".json").read_text())
    assert provenance["source"] == str(Path(best["run_dir"]) / "checkpoint.pt")

    # More epochs for one mode: its runs continue from their checkpoints (--resume); the others stay.
    first_rows = {run.name: _rows(run)[0] for run in runs}
    hierarchical = [run for run in runs if run.name.startswith("hierarchical")]
    assert main(_args(tmp_path, "--epochs", "2", modes=("hierarchical",))) == 0
    for run in runs:
        rows = _rows(run)
        assert rows[0] == first_rows[run.name]
        assert (
            len(rows) == load_checkpoint(run / "checkpoint.pt")["epoch"] == (2 if run in hierarchical else 1)
        )
    assert "| sparse" not in (results / "README.md").read_text()

    # Nothing left to do: no run trains again and every test, the confirmation too, comes from its cache.
    stamps = {
        p: p.stat().st_mtime_ns for run in hierarchical for p in (run / "checkpoint.pt", run / "eval.json")
    }
    report_before = (results / "README.md").read_text()
    tests_run: list[int] = []
    real_evaluate = experiment.evaluate

    def counting_evaluate(config):
        tests_run.append(config.seed)
        return real_evaluate(config)

    monkeypatch.setattr("stack.policy.experiment.evaluate", counting_evaluate)
    assert main(_args(tmp_path, "--epochs", "2", modes=("hierarchical",))) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert tests_run == []
    assert (results / "README.md").read_text() == report_before
    # Another confirmation seed is another test: the best run is tested again, the others are not.
    assert main(_args(tmp_path, "--epochs", "2", "--confirm-seed", "2", modes=("hierarchical",))) == 0
    assert tests_run == [2]
    assert json.loads((results / "summary.json").read_text())["confirmation"]["seed"] == 2

    # Kept runs must be the runs asked for: other settings are refused by name, other threads not.
    capsys.readouterr()
    assert main(_args(tmp_path, "--epochs", "2", "--steps-per-epoch", "128", modes=("hierarchical",))) == 2
    assert "steps_per_epoch = 64 in the checkpoint, 128 now" in capsys.readouterr().err
    assert main(_args(tmp_path, "--epochs", "2", "--torch-threads", "2", modes=("hierarchical",))) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # An unfinished run goes on with the threads it began with (they change its numbers).
    sparse = tmp_path / "runs" / "sparse-seed0"
    assert load_checkpoint(sparse / "checkpoint.pt")["config"]["torch_threads"] == 1
    other_threads = _args(tmp_path, "--epochs", "2", "--torch-threads", "2", modes=("sparse",), seeds=("0",))
    assert main(other_threads) == 0
    assert load_checkpoint(sparse / "checkpoint.pt")["epoch"] == 2
    assert load_checkpoint(sparse / "checkpoint.pt")["config"]["torch_threads"] == 1


def test_a_failed_run_names_its_log_and_stops_before_the_report(tmp_path, point_env_path, capsys):
    args = _args(
        tmp_path, "--epochs", "1", env="point_env:NoSuchEnv-v0", modes=("hierarchical",), seeds=("0",)
    )
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "training failed: hierarchical seed 0 exited with" in err
    assert str(tmp_path / "runs" / "hierarchical-seed0" / "train.log") in err
    assert "NoSuchEnv" in err
    assert not (tmp_path / "results" / "README.md").exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"seeds": (0, 0)}, "no repeats"),
        ({"reward_modes": ()}, "reward_modes"),
        ({"eval_seed": 1, "confirm_seed": 1}, "other episodes"),
        ({"jobs": 0}, "jobs"),
        ({"epochs": 0}, "epochs"),
        ({"curriculum_epochs": -1}, "curriculum_epochs"),
        ({"channels": (4, 0, 8)}, "channels"),
    ],
)
def test_invalid_experiments_are_refused(options, message):
    with pytest.raises(PolicyError, match=message):
        ExperimentConfig(**options)


def test_an_invalid_experiment_on_the_command_line_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--eval-seed", "1"])
    assert exit_.value.code == 2
    assert "confirm_seed" in capsys.readouterr().err


def test_a_terminated_experiment_stops_its_trainers(tmp_path, point_env_path):
    """SIGTERM (kill, a scheduler's stop) ends the runs' trainers too, as Ctrl-C does; rerun resumes."""
    args = _args(tmp_path, "--epochs", "200", modes=("sparse",), seeds=("0",))
    command = [sys.executable, "-m", "stack.policy.experiment", *args]
    experiment = subprocess.Popen(command, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    progress = tmp_path / "runs" / "sparse-seed0" / "progress.csv"
    try:
        deadline = time.monotonic() + 60
        while not (progress.exists() and len(_rows(progress.parent)) >= 1):
            assert time.monotonic() < deadline and experiment.poll() is None, "no epoch was trained"
            time.sleep(0.1)
        children = Path(f"/proc/{experiment.pid}/task/{experiment.pid}/children").read_text().split()
        assert children, "the experiment runs its trainer as a child process"
        experiment.send_signal(signal.SIGTERM)
        _, err = experiment.communicate(timeout=30)
    finally:
        experiment.kill()
    assert experiment.returncode == 130, err
    assert "the same command resumes" in err
    assert not any(Path(f"/proc/{pid}").exists() for pid in children)


def test_the_report_goes_beside_the_runs_unless_told(tmp_path):
    """A smoke run from the checkout must not overwrite the published report under docs/results."""
    assert ExperimentConfig(out_dir=tmp_path / "runs").report_path == tmp_path / "runs" / "report"
    assert ExperimentConfig(report_dir=tmp_path / "r").report_path == tmp_path / "r"


def test_the_confirmation_is_tested_again_when_its_checkpoint_or_figures_changed(tmp_path, monkeypatch):
    run_dir = tmp_path / "runs" / "hierarchical-seed0"
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"weights")
    config = ExperimentConfig(out_dir=tmp_path / "runs", report_dir=tmp_path / "report")
    best = RunResult("hierarchical", 0, run_dir, [], {})
    tests_run: list[Path] = []

    class Report:
        def __init__(self, out: Path) -> None:
            out.mkdir(parents=True, exist_ok=True)
            self.png = out / "joint_angles.png"
            self.png.write_bytes(b"figure %d" % len(tests_run))
            (out / "eval.json").write_text("{}")  # as evaluate writes it beside the figures

        def to_json(self) -> dict[str, Any]:
            return {"successes": 1, "figures": {"joint_angles": str(self.png), "gif": None, "note": None}}

    def fake_evaluate(eval_config):
        tests_run.append(eval_config.checkpoint)
        return Report(eval_config.out)

    monkeypatch.setattr("stack.policy.experiment.evaluate", fake_evaluate)
    assert experiment.confirm_best(config, best)["successes"] == 1
    assert experiment.confirm_best(config, best)["successes"] == 1
    assert len(tests_run) == 1  # the second came from confirm.json
    png = tmp_path / "report" / "joint_angles.png"
    png.write_bytes(b"another run's figure")
    experiment.confirm_best(config, best)
    png.unlink()
    experiment.confirm_best(config, best)
    (run_dir / "checkpoint.pt").write_bytes(b"trained further")
    experiment.confirm_best(config, best)
    experiment.confirm_best(dataclasses.replace(config, baselines=False), best)
    assert len(tests_run) == 5
    assert png.read_bytes() == b"figure 5"  # the last test wrote it
    (tmp_path / "report" / "eval.json").unlink()  # the report folder made again, say
    experiment.confirm_best(dataclasses.replace(config, baselines=False), best)
    assert len(tests_run) == 6 and (tmp_path / "report" / "eval.json").exists()
