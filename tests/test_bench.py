"""The bench scripts' bookkeeping and input checks, without running a benchmark: bench/sb3_learning.py
(which earlier reports --extend accepts, what the report says about where each seed came from) and
bench/train.py's --channels. SB3 itself is not needed (nor imported) for these."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("sb3_learning", ROOT / "bench" / "sb3_learning.py")
assert _spec is not None and _spec.loader is not None
sb3_learning = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sb3_learning)

SETTINGS = {"sb3_version": "2.9.2", "reward_mode": "hierarchical_once", "steps": 200000, "num_envs": 2}
HEADER = "python bench/sb3_learning.py --seeds 0 1 2 --extend x/summary.json --report-dir x"


def _cell(successes: int, trials: int) -> dict[str, Any]:
    return {
        "trials": trials,
        "successes": successes,
        "mean_steps_success": 20.0 if successes else None,
        "wilson_95": [0.0, 1.0],
    }


def _run(seed: int, trained_by: str | None, tested_by: str | None, successes: int = 0) -> dict[str, Any]:
    training: dict[str, Any] = {
        "rollouts": [{"steps": 4096, "success_rate": float("nan")}],
        "wall_s": 60.0,
        "steps_per_s": 70.0,
    }
    if trained_by is not None:
        training["command"] = trained_by
    run = {
        "seed": seed,
        "run_dir": f"runs/sb3-learning/seed{seed}",
        "training": training,
        "test": {"50": _cell(successes, 50)},
    }
    if tested_by is not None:
        run["tested_by"] = tested_by
    return run


def _write(tmp_path: Path, report: dict[str, Any]) -> Path:
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(report))
    return path


def test_extend_refuses_a_missing_file_and_a_file_that_is_not_a_report(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"not a summary\.json written by this script"):
        sb3_learning.earlier_report(tmp_path / "absent.json", SETTINGS)
    with pytest.raises(ValueError, match=r"not a summary\.json written by this script"):
        sb3_learning.earlier_report(_write(tmp_path, {"runs": [{"seed": 0}]}), SETTINGS)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"not a summary\.json"):
        sb3_learning.earlier_report(tmp_path / "broken.json", SETTINGS)


def test_extend_refuses_other_settings_naming_both_values(tmp_path: Path) -> None:
    path = _write(tmp_path, {**SETTINGS, "steps": 1000, "command": HEADER, "runs": [_run(0, None, None)]})
    with pytest.raises(ValueError, match=r"\(steps 1000 there, 200000 here\); give the same options"):
        sb3_learning.earlier_report(path, SETTINGS)


def test_extend_reads_runs_written_before_tested_by(tmp_path: Path) -> None:
    """An older report named the testing command in ``command`` (or only in its header)."""
    older = _run(0, None, None)
    older["command"] = "python bench/sb3_learning.py --seeds 0"
    report = {**SETTINGS, "command": HEADER, "runs": [older, _run(1, None, None)]}
    runs = sb3_learning.earlier_report(_write(tmp_path, report), SETTINGS)["runs"]
    assert [r["tested_by"] for r in runs] == ["python bench/sb3_learning.py --seeds 0", HEADER]
    assert all("command" not in r and r["training"]["command"] is None for r in runs)


def test_an_earlier_reports_curves_are_taken_only_where_they_came_from_the_same_summary() -> None:
    kept = [[{"epoch": 1, "success_rate": None}, {"epoch": 2, "success_rate": 0.25}]]
    report = {"ours_curves_of": "docs/results/a/summary.json", "ours_curves": kept}
    curves = sb3_learning.earlier_curves(report, "docs/results/a/summary.json")
    assert curves[0][1] == {"epoch": 2.0, "success_rate": 0.25}
    assert math.isnan(curves[0][0]["success_rate"])  # an empty cell
    assert sb3_learning.earlier_curves(report, "docs/results/b/summary.json") == []
    assert sb3_learning.earlier_curves({}, None) == []


def test_provenance_names_only_what_the_header_did_not_do() -> None:
    earlier = "python bench/sb3_learning.py --seeds 0 1 --report-dir x"
    trainer = "python bench/sb3_learning.py --seeds 2"
    runs = [
        _run(0, earlier, earlier),
        _run(1, earlier, earlier),
        _run(2, trainer, HEADER),
        _run(3, HEADER, HEADER),
    ]
    text = "\n".join(sb3_learning.provenance(runs, HEADER))
    assert "Seeds 0, 1 were trained and tested by an earlier run of\n\n    " + earlier in text
    assert "Seed 2 was trained by\n\n    " + trainer + "\n\nand tested by the command above." in text
    assert "Seed 3" not in text and HEADER not in text
    assert sb3_learning.provenance([_run(3, HEADER, HEADER)], HEADER) == []


def test_provenance_of_a_seed_trained_and_tested_by_two_earlier_runs() -> None:
    trainer, tester = (
        "python bench/sb3_learning.py --seeds 2",
        "python bench/sb3_learning.py --seeds 2 --json",
    )
    text = "\n".join(sb3_learning.provenance([_run(2, trainer, tester)], HEADER))
    assert text.startswith("Seed 2 was trained by\n\n    " + trainer)
    assert "and tested by an earlier run of\n\n    " + tester in text


def test_provenance_of_a_model_whose_log_names_no_trainer() -> None:
    text = "\n".join(sb3_learning.provenance([_run(2, None, HEADER)], HEADER))
    assert text.startswith("Seed 2 was trained before (the training log names no command)")
    assert "tested by the command above." in text


def test_report_lists_every_seed_and_its_provenance(tmp_path: Path) -> None:
    earlier = "python bench/sb3_learning.py --seeds 0 --report-dir x"
    runs = [_run(0, earlier, earlier, successes=44), _run(1, HEADER, HEADER)]
    result = {
        **SETTINGS,
        "command": HEADER,
        "trials": [50],
        "test_seed": 0,
        "machine": "test CPU",
        "runs": runs,
        "summary": sb3_learning.summarize(runs, SETTINGS["reward_mode"], [50]),
    }
    figure = sb3_learning.curves_figure([r["training"] for r in runs], [], 4000, tmp_path / "curves.png")
    text = sb3_learning.write_report(result, [], tmp_path, figure).read_text()
    assert "| 0    | 44/50" in text and "| 1    | 0/50" in text
    assert "Seed 0 was trained and tested by an earlier run of" in text and "Seed 1" not in text
    assert "44, 0" in text  # the per-seed column of the summary row
    assert json.loads((tmp_path / "summary.json").read_text())["runs"][0]["tested_by"] == earlier


def test_train_bench_refuses_bad_channels_before_anything_runs() -> None:
    """bench/train.py's --channels goes through NetworkConfig's check, before SB3 is looked for."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "train.py"), "--channels", "4", "0", "8"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2
    assert "--channels: NetworkConfig.channels = (4, 0, 8); it needs three positive integers" in done.stderr


@pytest.mark.parametrize(
    ("option", "message"),
    [("--repeats", "--repeats 0: give at least 1"), ("--rounds", "--rounds 0: give at least 1")],
)
def test_train_bench_refuses_nothing_to_time_before_anything_runs(option: str, message: str) -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "train.py"), option, "0"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2 and message in done.stderr


def test_train_bench_projects_the_schedule_from_its_epochs_and_pairs_the_rounds() -> None:
    spec = importlib.util.spec_from_file_location("train_bench", ROOT / "bench" / "train.py")
    assert spec is not None and spec.loader is not None
    train_bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train_bench)
    # 2 epochs of 30 s and 6 s of setup: 50 epochs take 25 min, plus the setup once (not 50 times).
    ours = {"steps": 8000, "rollout_s": 20.0, "update_s": 40.0, "other_s": 6.0, "steps_per_s": 120.0}
    assert train_bench.projected_minutes(ours) == pytest.approx(25.1)
    whole = {"steps": 200000, "rollout_s": 400.0, "update_s": 1100.0, "other_s": 5.0}
    assert train_bench.projected_minutes(whole) == pytest.approx(1505.0 / 60)  # as measured
    rounds = [(ours, {"steps_per_s": 60.0}), ({"steps_per_s": 100.0}, {"steps_per_s": 80.0})]
    assert train_bench.paired_ratios(rounds) == [2.0, 1.25]


def test_observation_bench_fit_of_a_step_count_is_the_seeds_alone() -> None:
    """--gradient-steps makes the camera comparison repeatable (a time budget depends on the load)."""
    spec = importlib.util.spec_from_file_location("observation_bench", ROOT / "bench" / "observation.py")
    assert spec is not None and spec.loader is not None
    observation = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(observation)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (64, 4, 84, 84), dtype=np.uint8)
    vectors = rng.normal(0.0, 0.05, (64, 3)).astype(np.float32)
    data = (images[:48], vectors[:48]), (images[48:], vectors[48:])
    first, second = (observation.fit(*data, seconds=0.0, seed=3, gradient_steps=3) for _ in range(2))
    assert first == second and first["gradient_steps"] == 3
