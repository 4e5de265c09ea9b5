import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from stack.policy.evaluate import Episode, EvalConfig, EvalReport
from stack.policy.experiment import pick_best
from stack.policy.report import (
    ExperimentResults,
    RunResult,
    eval_table,
    markdown_table,
    run_curve,
    summarize_modes,
    write_gif,
    write_report,
)
from stack.policy.stats import t_interval, wilson_interval

TRIALS = (10, 30, 50)


def _evaluation(failures: list[int], steps: int = 20) -> dict:
    """A test's JSON object with 50 episodes that fail at the given indices."""
    episodes = [
        Episode(
            seed=i,
            success=i not in failures,
            steps=steps + i % 3,
            episode_return=1.0,
            final_dis=0.01,
            ended="terminated",
        )
        for i in range(50)
    ]
    report = EvalReport(
        EvalConfig(trials=TRIALS, out=None), "env", "mode", "rgbd", {"policy": episodes}, {"policy": "PPO"}
    )
    return report.to_json()


def _cells(text: str, label: str) -> list[str]:
    """The cells after the label of the first table row whose first cell is ``label``."""
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0] == label:
            return cells[1:]
    raise AssertionError(f"no row {label!r} in:\n{text}")


def _rows(rate: float) -> list[dict]:
    return [
        {"epoch": e, "return_mean": e * rate, "success_rate": min(1.0, e * rate / 5), "time_s": 60.0 * e}
        for e in range(1, 6)
    ]


def _runs(tmp_path: Path) -> list[RunResult]:
    # hierarchical: 47, 49, 50 of 50; sparse: 20, 22, 25 of 50.
    failures = {
        ("hierarchical", 0): [3, 12, 40],
        ("hierarchical", 1): [45],
        ("hierarchical", 2): [],
        ("sparse", 0): list(range(30)),
        ("sparse", 1): list(range(28)),
        ("sparse", 2): list(range(25, 50)),
    }
    return [
        RunResult(
            mode,
            seed,
            tmp_path / f"{mode}-seed{seed}",
            _rows(1.0 if mode == "sparse" else 2.0),
            _evaluation(f),
        )
        for (mode, seed), f in failures.items()
    ]


def test_mode_summary_pools_seeds_and_takes_the_t_interval(tmp_path):
    modes = summarize_modes(_runs(tmp_path), TRIALS)
    h, s = modes["hierarchical"], modes["sparse"]
    assert h.successes == {10: [9, 10, 10], 30: [28, 30, 30], 50: [47, 49, 50]}
    assert s.successes == {10: [0, 0, 10], 30: [0, 2, 25], 50: [20, 22, 25]}
    mean, low, high = t_interval([0.94, 0.98, 1.0])
    assert h.rate_t == pytest.approx((mean, low, 1.0))
    assert high > 1.0  # clipped in the summary
    assert h.pooled_wilson == pytest.approx((146 / 150, *wilson_interval(146, 150)))


def _experiment(runs: list[RunResult], confirmation: dict) -> ExperimentResults:
    return ExperimentResults(
        runs=runs,
        trials=TRIALS,
        eval_seed=0,
        best=pick_best(runs, 50),
        confirmation=confirmation,
        confirm_seed=1,
        settings={
            "preset": "paper",
            "epochs": 5,
            "steps_per_epoch": 4000,
            "num_envs": 1,
            "env_id": "env",
            "obs_mode": "rgbd",
        },
        command="python -m stack.policy.experiment",
        figures={"joint_angles": "joint_angles.png", "gif": "episode.gif", "row": "policy", "note": None},
    )


def test_report_puts_the_table_beside_the_papers_and_states_the_findings(tmp_path):
    results = _experiment(_runs(tmp_path), _evaluation([7]))
    out = tmp_path / "results"
    text = write_report(results, out).read_text()
    h_low, h_high = wilson_interval(146, 150)
    t_mean, t_low, _ = t_interval([0.94, 0.98, 1.0])
    assert _cells(text, "hierarchical (3 seeds)") == [
        "9.7/10",
        "29.3/30",
        "48.7/50",
        f"{t_mean:.2f} [{t_low:.2f}, 1.00]",
        f"0.97 [{h_low:.2f}, {h_high:.2f}]",
    ]
    assert _cells(text, "sparse (3 seeds)")[:3] == ["3.3/10", "9.0/30", "22.3/50"]
    assert _cells(text, "paper: improved PPO")[:3] == ["9/10", "26/30", "47/50"]
    assert _cells(text, "paper: traditional PPO")[:3] == ["4/10", "17/30", "22/50"]
    assert _cells(text, "hierarchical")[:5] == ["0", "9/10", "28/30", "47/50", "[0.84, 0.98]"]
    assert "`hierarchical`, seed 2 (50/50)" in text
    assert "not met on average over seeds (48.7/50); its best run scored 50/50" in text
    assert "The chosen run on the confirmation episodes: 49/50." in text
    assert "The hierarchical reward learns better here" in text
    assert "![joint angles](joint_angles.png)" in text and "![episode](episode.gif)" in text
    assert "first successful grasp of that test (PPO)" in text
    assert "The networks' updates ran in a format not recorded in every run" in text
    image = Image.open(out / "reward_curves.png")
    assert image.format == "PNG" and image.size == (1320, 480)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["modes"]["sparse"]["successes"]["50"] == [20, 22, 25]
    assert summary["best"]["seed"] == 2 and "episodes" not in summary["confirmation"]
    assert summary["paper"]["paper: improved PPO"] == {"10": 9, "30": 26, "50": 47}
    sparse = summary["runs"][3]
    assert sparse["reward_mode"] == "sparse" and sparse["curve"] == {
        "return_mean": [1.0, 2.0, 3.0, 4.0, 5.0],
        "success_rate": [0.2, 0.4, 0.6, 0.8, 1.0],
    }


def test_run_curve_keeps_the_drawn_columns_with_empty_cells_as_null():
    """As progress.csv gives them: strings, an empty cell where no episode ended in the epoch."""
    rows = [
        {"epoch": "1", "return_mean": "", "success_rate": ""},
        {"return_mean": "-0.4", "success_rate": "0.5"},
    ]
    curve = run_curve(rows)
    assert curve == {"return_mean": [None, -0.4], "success_rate": [None, 0.5]}
    assert json.loads(json.dumps(curve, allow_nan=False)) == curve


@pytest.mark.parametrize(
    ("failures", "finding"),
    [
        ([0], "The sparse reward learns as well here"),
        (list(range(50)), "Neither the hierarchical nor the sparse"),
    ],
)
def test_sparse_as_good_as_hierarchical_is_said_so(tmp_path, failures, finding):
    runs = [
        RunResult(m, s, tmp_path, _rows(1.0), _evaluation(failures))
        for m in ("hierarchical", "sparse")
        for s in (0, 1)
    ]
    settings = {"preset": "paper", "epochs": 5, "steps_per_epoch": 4000, "env_id": "env", "obs_mode": "rgbd"}
    results = ExperimentResults(runs, TRIALS, 0, pick_best(runs, 50), None, 1, settings, "cmd")
    assert finding in write_report(results, tmp_path / "results").read_text()


@pytest.mark.parametrize(
    ("hierarchical_failures", "sparse_failures", "finding"),
    [
        (list(range(40)), [0], "The sparse reward learns better here"),
        ([], list(range(40)), "The hierarchical reward learns better here"),
        # 100/100 against 96/100: the sparse rate lies below the other interval, but the two overlap.
        ([], [0, 1], "The two rewards are not separated here"),
    ],
)
def test_the_finding_on_sparse_follows_both_intervals(
    tmp_path, hierarchical_failures, sparse_failures, finding
):
    failures = {"hierarchical": hierarchical_failures, "sparse": sparse_failures}
    runs = [
        RunResult(mode, seed, tmp_path, _rows(1.0), _evaluation(failures[mode]))
        for mode in ("hierarchical", "sparse")
        for seed in (0, 1)
    ]
    settings = {"preset": "paper", "epochs": 5, "steps_per_epoch": 4000, "env_id": "env", "obs_mode": "rgbd"}
    results = ExperimentResults(runs, TRIALS, 0, pick_best(runs, 50), None, 1, settings, "cmd")
    text = write_report(results, tmp_path / "results").read_text()
    assert finding in text
    assert sum(phrase in text for phrase in ("learns better", "learns as well", "not separated")) == 1


def test_a_best_run_among_runs_that_all_failed_is_not_called_chosen(tmp_path):
    runs = [RunResult("hierarchical", s, tmp_path, _rows(1.0), _evaluation(list(range(50)))) for s in (0, 1)]
    settings = {"preset": "paper", "epochs": 5, "steps_per_epoch": 4000, "env_id": "env", "obs_mode": "rgbd"}
    results = ExperimentResults(runs, TRIALS, 0, pick_best(runs, 50), None, 1, settings, "cmd")
    text = write_report(results, tmp_path / "results").read_text()
    assert "No run grasped in the 50 test episodes, so none is best" in text and "Chosen by" not in text


def test_a_curriculum_is_said_and_its_absence_is_not(tmp_path):
    runs = [RunResult("hierarchical_once", s, tmp_path, _rows(1.0), _evaluation([])) for s in (0, 1)]
    settings = {"preset": "paper", "epochs": 5, "steps_per_epoch": 4000, "env_id": "env", "obs_mode": "rgbd"}
    texts = []
    for curriculum in (None, 0, 3):
        extra = {} if curriculum is None else {"curriculum_epochs": curriculum}
        results = ExperimentResults(runs, TRIALS, 0, pick_best(runs, 50), None, 1, settings | extra, "cmd")
        texts.append(write_report(results, tmp_path / f"results{curriculum}").read_text())
    assert "start-state" not in texts[0] and "start-state" not in texts[1]
    assert "start-state curriculum (`--curriculum-epochs 3`)" in texts[2]
    assert "none at epoch 4 and after" in texts[2]


def test_pick_best_takes_most_successes_then_fewest_steps(tmp_path):
    many = RunResult("sparse", 0, tmp_path, [], _evaluation([1], steps=30))
    fast = RunResult("hierarchical", 1, tmp_path, [], _evaluation([2], steps=10))
    slow = RunResult("hierarchical", 0, tmp_path, [], _evaluation([2, 3], steps=5))
    assert pick_best([slow, many, fast], 50) is fast
    assert pick_best([slow, many], 50) is many


def test_eval_table_and_markdown_table():
    table = eval_table(_evaluation([0, 1]))
    assert "| PPO                    | 8/10 (21.0) |" in table
    assert eval_table(_evaluation([]), paper=False).count("\n") == 2
    assert markdown_table(["a", "bb"], [["ccc", "d"]]) == "| a   | bb |\n|-----|----|\n| ccc | d  |"


def test_gif_keeps_at_most_max_frames_and_scales_to_size(tmp_path):
    frames = [np.zeros((20, 10, 3), dtype=np.uint8) for _ in range(400)]
    for i, frame in enumerate(frames):
        frame[i % 20, (i // 20) % 10] = 255  # no two neighbours alike (a GIF merges equal frames)
    gif = Image.open(write_gif(frames, tmp_path / "a.gif", size=64, fps=10))
    assert gif.size == (32, 64) and getattr(gif, "n_frames", 1) == 300
    with pytest.raises(ValueError, match="no frames"):
        write_gif([], tmp_path / "b.gif", 64, 10)


def test_report_names_the_update_format_of_each_run(tmp_path):
    runs = [
        dataclasses.replace(run, update_dtype="bfloat16" if run.seed == 0 else "float32")
        for run in _runs(tmp_path)
    ]
    text = write_report(_experiment(runs, _evaluation([7])), tmp_path / "results").read_text()
    assert (
        "updates ran in bfloat16 in hierarchical 0, sparse 0; float32 in hierarchical 1, hierarchical 2, "
        "sparse 1, sparse 2 (`--ppo.precision auto`" in text
    )
    summary = json.loads((tmp_path / "results" / "summary.json").read_text())
    formats = [run["update_dtype"] for run in summary["runs"]]
    assert formats == ["bfloat16", "float32", "float32", "bfloat16", "float32", "float32"]


def test_one_lucky_seed_does_not_make_a_reward_better(tmp_path):
    """The runs compared are the seeds': pooled episodes apart, seeds overlapping, is no verdict."""
    hierarchical = [[], list(range(50)), list(range(50))]  # 50, 0 and 0 of 50
    runs = [
        RunResult("hierarchical", s, tmp_path, _rows(1.0), _evaluation(f)) for s, f in enumerate(hierarchical)
    ]
    runs += [RunResult("sparse", s, tmp_path, _rows(1.0), _evaluation(list(range(45)))) for s in range(3)]
    settings = {"preset": "paper", "epochs": 5, "steps_per_epoch": 4000, "env_id": "env", "obs_mode": "rgbd"}
    results = ExperimentResults(runs, TRIALS, 0, pick_best(runs, 50), None, 1, settings, "cmd")
    text = write_report(results, tmp_path / "results").read_text()
    assert "learns better" not in text and "learns as well" not in text
    assert (
        "The two rewards are not separated here: sparse 0.10 [0.06, 0.16] against `hierarchical` 0.33" in text
    )
    assert "over seeds (t) sparse 0.10 [0.10, 0.10] against 0.33 [0.00, 1.00]" in text
