import dataclasses
import json
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import point_env
import pytest
from cli_helpers import run_module
from PIL import Image

from stack.policy import evaluate as evaluate_module
from stack.policy.checkpoint import load_checkpoint, save_checkpoint
from stack.policy.config import PPOConfig, TrainConfig
from stack.policy.evaluate import (
    EVAL_SEED_BASE,
    SEEDS_PER_TEST,
    ControllerFactory,
    EvalConfig,
    check_held_out,
    episode_seeds,
    evaluate,
    format_table,
    joint_positions,
    main,
    summarize,
)
from stack.policy.exceptions import CheckpointError, PolicyError
from stack.policy.train import epoch_seeds, train

ENV = "point_env:PointTarget-v0"


class JointPointEnv(point_env.PointTargetEnv):
    """The point env with a camera (``render``) and two "joints" (the point's x, y) in ``info``."""

    metadata = {"render_modes": ["rgb_array"]}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self, render_mode=None, **kwargs):
        super().__init__(**kwargs)
        self.render_mode = render_mode
        self.rendered = 0

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        return obs, {**info, "joint_positions": self.point.copy()}

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {**info, "joint_positions": self.point.copy()}

    def render(self):
        self.rendered += 1
        frame = np.zeros((32, 48, 3), dtype=np.uint8)
        col, row = ((self.point + 1.0) / 2.0 * [47, 31]).round().astype(int).clip(0, [47, 31])
        frame[row, col] = 255
        return frame


def _centroid(channel: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(channel)
    return np.array([cols.mean(), rows.mean()])


class Greedy:
    """Moves the point at the target, from the pixels of channels 0 (point) and 1 (target)."""

    def __call__(self, obs, info):
        delta = (_centroid(obs[1]) - _centroid(obs[0])) * 2.0 / (point_env.SIZE - 1)
        return np.clip(np.r_[delta / point_env.STEP, 0.0], -1.0, 1.0).astype(np.float32)


class Away:
    """Runs from the target at full speed until it leaves the square: every episode fails."""

    def __call__(self, obs, info):
        delta = _centroid(obs[1]) - _centroid(obs[0])
        return np.r_[-np.sign(delta), 0.0].astype(np.float32)


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return run_module("stack.policy.evaluate", *args, timeout=timeout)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A one-epoch policy of the point env."""
    out = tmp_path_factory.mktemp("run")
    config = TrainConfig(
        env_id=ENV,
        epochs=1,
        steps_per_epoch=64,
        out_dir=out,
        progress=False,
        tensorboard=False,
        torch_threads=1,
        ppo=PPOConfig(train_pi_iters=5, train_v_iters=5),
    )
    return train(config).checkpoint


def test_episode_seeds_are_held_out_and_the_trial_counts_are_prefixes():
    seeds = episode_seeds(3, 50)
    assert seeds == list(range(EVAL_SEED_BASE + 3 * SEEDS_PER_TEST, EVAL_SEED_BASE + 3 * SEEDS_PER_TEST + 50))
    assert episode_seeds(3, 10) == seeds[:10]
    assert not set(seeds) & set(episode_seeds(4, 50))
    with pytest.raises(PolicyError, match="at most"):
        episode_seeds(0, SEEDS_PER_TEST + 1)


def test_a_test_seed_that_training_used_is_refused():
    config = TrainConfig(seed=5, epochs=3, num_envs=2)
    check_held_out(config, episode_seeds(0, 50))
    used = epoch_seeds(5, 2, 2)[1]
    with pytest.raises(PolicyError, match=f"{used}.*another --seed"):
        check_held_out(config, [used, 1, 2])


def test_cli_json_prints_one_object_whose_columns_are_prefixes_of_one_sequence(checkpoint, tmp_path):
    result = _cli(
        "--checkpoint",
        str(checkpoint),
        "--trials",
        "10",
        "30",
        "50",
        "--seed",
        "2",
        "--json",
        "--out",
        str(tmp_path / "out"),
    )
    assert result.returncode == 0, result.stderr
    data = json.loads(result.stdout)  # the whole of stdout is one object
    assert (data["trials"], data["seed"], data["row"]) == (50, 2, "policy")
    episodes = data["episodes"]["policy"]
    assert [e["seed"] for e in episodes] == episode_seeds(2, 50)
    for n in (10, 30, 50):
        cell = data["table"]["policy"][str(n)]
        assert cell["successes"] == sum(e["success"] for e in episodes[:n])
        assert cell["mean_steps"] == pytest.approx(np.mean([e["steps"] for e in episodes[:n]]))
        assert cell["wilson_95"][0] <= cell["success_rate"] <= cell["wilson_95"][1]
    assert data["successes"] == data["table"]["policy"]["50"]["successes"]
    assert (data["env_id"], data["reward_mode"]) == (ENV, "hierarchical_once")
    saved = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert saved["episodes"] == data["episodes"]


def test_the_same_seed_gives_the_same_episodes(checkpoint):
    config = EvalConfig(checkpoint=checkpoint, trials=(20,), seed=1, out=None, progress=False)
    first, again = evaluate(config), evaluate(config)
    other = evaluate(EvalConfig(checkpoint=checkpoint, trials=(20,), seed=7, out=None, progress=False))
    assert first.to_json()["episodes"] == again.to_json()["episodes"]
    assert first.to_json()["episodes"] != other.to_json()["episodes"]


def test_figure_4_and_the_gif_show_the_first_successful_episode(tmp_path):
    envs = []

    def make_env():
        envs.append(JointPointEnv(render_mode="rgb_array"))
        return envs[-1]

    out = tmp_path / "figures"
    config = EvalConfig(policy=False, baselines=True, trials=(5, 10), out=out, progress=False)
    baselines: dict[str, ControllerFactory] = {
        "away": lambda env, seed: Away(),
        "greedy": lambda env, seed: Greedy(),
    }
    report = evaluate(config, make_env=make_env, baselines=baselines)
    assert [report.summary(name, 10).successes for name in ("away", "greedy")] == [0, 10]
    first = report.rows["greedy"][0]
    assert first.success and first.ended == "terminated"
    assert first.joints is not None and first.joints.shape == (first.steps + 1, 2)
    # The "joints" are the point's positions: they move by at most STEP per axis and step.
    assert np.all(np.abs(np.diff(first.joints, axis=0)) <= point_env.STEP + 1e-9)

    assert report.figures["row"] == "greedy"
    png = Image.open(out / "joint_angles.png")
    assert png.format == "PNG" and png.size == (840, 480)
    gif = Image.open(out / "episode.gif")
    # The 48 x 32 render beside the 32 x 32 observation, enlarged to a 512 px long side.
    assert gif.format == "GIF" and gif.size == (512, 205)
    assert getattr(gif, "n_frames", 1) == first.steps + 1
    # Frames are rendered only until the first success: the failing row's 10 episodes and one more.
    assert envs[0].rendered == sum(e.steps + 1 for e in report.rows["away"]) + first.steps + 1
    saved = json.loads((out / "eval.json").read_text())
    assert saved["figures"]["joint_angles"] == str(out / "joint_angles.png")
    assert saved["table"]["away"]["10"]["mean_steps_success"] is None

    # A test without a success into the same folder: the earlier figures do not stay as if its own.
    again = evaluate(config, make_env=make_env, baselines={"away": baselines["away"]})
    assert again.figures["note"] == "no successful episode: no joint-angle figure and no GIF"
    assert not (out / "joint_angles.png").exists() and not (out / "episode.gif").exists()


def test_table_lists_every_row_and_the_papers_numbers(tmp_path):
    config = EvalConfig(policy=False, baselines=True, trials=(10, 30, 50), out=None, progress=False)
    report = evaluate(config, make_env=JointPointEnv, baselines={"greedy": lambda env, seed: Greedy()})
    table = format_table(report)
    greedy = report.summary("greedy", 30)
    assert "| greedy " in table and f"30/30 ({greedy.mean_steps_success:.1f})" in table
    assert "| paper: improved PPO    | 9/10" in table and "22/50" in table
    assert summarize(report.rows["greedy"], 10).trials == 10


def test_a_bad_action_is_refused_with_its_episode():
    def nan(env, seed):
        return lambda obs, info: np.full(3, np.nan, dtype=np.float32)

    config = EvalConfig(policy=False, baselines=True, trials=(2,), out=None, progress=False)
    with pytest.raises(PolicyError, match=f"episode seed {EVAL_SEED_BASE}.*3 finite"):
        evaluate(config, make_env=JointPointEnv, baselines={"nan": nan})


def test_missing_and_corrupt_checkpoints_give_clear_errors(tmp_path, capsys, monkeypatch):
    with pytest.raises(CheckpointError, match=r"no checkpoint at .*nothing.pt; check the path"):
        evaluate(EvalConfig(checkpoint=tmp_path / "nothing.pt", out=None))
    shipped = tmp_path / "shipped" / "policy.pt"
    monkeypatch.setattr(evaluate_module, "SHIPPED_CHECKPOINT", shipped)
    with pytest.raises(CheckpointError, match=r"shipped policy is missing: .*experiment --ship"):
        evaluate(EvalConfig(checkpoint=shipped, out=None))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 not really a checkpoint")
    assert main(["--checkpoint", str(corrupt), "--json", "--out", "None"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "cannot be read" in captured.err and str(corrupt) in captured.err


def test_an_observation_mode_the_policy_did_not_see_is_refused(checkpoint):
    with pytest.raises(PolicyError, match="gray4 differs from the 'rgbd' observations"):
        evaluate(EvalConfig(checkpoint=checkpoint, obs_mode="gray4", out=None))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"trials": ()}, "trials"),
        ({"trials": (SEEDS_PER_TEST + 1,)}, "trials"),
        ({"policy": False}, "--no-policy needs --baselines"),
        ({"seed": -1}, "seed"),
    ],
)
def test_invalid_options_are_refused(options, message):
    with pytest.raises(PolicyError, match=message):
        EvalConfig(**options)


def test_an_invalid_option_on_the_command_line_is_a_usage_error(capsys):
    """tyro shows an InvalidConfig (a ValueError) as a usage error, exit 2; anything else as a traceback."""
    with pytest.raises(SystemExit) as exit_:
        evaluate_module.main(["--trials", "0"])
    assert exit_.value.code == 2
    assert "EvalConfig.trials" in capsys.readouterr().err


def test_joint_positions_come_from_the_task_envs_arm_driver():
    env = gym.make("stack/ArmGrasp-v0")
    try:
        _, info = env.reset(seed=3)
        q = joint_positions(env, info)
        assert q is not None and q.shape == (6,)
        np.testing.assert_array_equal(q, env.unwrapped.sim.read_state().positions)  # type: ignore[attr-defined]
        env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        moved = joint_positions(env, info)
        assert moved is not None and not np.allclose(moved, q)
    finally:
        env.close()
    assert joint_positions(point_env.PointTargetEnv(), {}) is None


@dataclasses.dataclass(frozen=True)
class PointSettings:
    step: float


def test_a_test_in_an_env_with_other_settings_says_which(checkpoint, tmp_path, capsys):
    class SettingsPointEnv(JointPointEnv):
        """With settings of its own in ``config``, as the task env has (the point env has none)."""

        def __init__(self, step: float) -> None:
            super().__init__()
            self.config = PointSettings(step)

    def make_env(step: float):
        return lambda: SettingsPointEnv(step)

    config = EvalConfig(checkpoint=checkpoint, trials=(2,), seed=3, baselines=False, out=None, progress=False)
    payload = load_checkpoint(checkpoint)
    assert payload["env"] is None  # trained without settings: nothing to compare
    evaluate(config, make_env=make_env(0.3))
    assert "other settings" not in capsys.readouterr().err
    payload["env"] = {"step": "0.25"}
    recorded = tmp_path / "recorded.pt"
    save_checkpoint(recorded, payload)
    evaluate(dataclasses.replace(config, checkpoint=recorded), make_env=make_env(0.25))
    assert "other settings" not in capsys.readouterr().err
    evaluate(dataclasses.replace(config, checkpoint=recorded), make_env=make_env(0.3))
    err = capsys.readouterr().err
    assert (
        f"warning: checkpoint {recorded} was trained in an env with other settings (step: 0.25 -> 0.3)"
        in (err)
    )
