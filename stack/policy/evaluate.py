"""The paper's grasp test on held-out seeds: ``python -m stack.policy.evaluate --help``.

A trained policy (the shipped one by default) and, with ``--baselines``, the random and scripted
baselines run the same seeded sequence of episodes; the 10, 30 and 50 trial columns are the first
10, 30 and 50 episodes of that sequence, as the paper's test grows. The policy acts
deterministically (the Gaussian's mean). Printed as the paper's Table 2 (successes and the mean
steps of the successful episodes). Into ``--out`` go ``eval.json``, the joint angles over the first
successful grasp as a PNG (the paper's Figure 4) and that episode as a GIF.

Held-out seeds: episode ``i`` of test seed ``S`` resets the env with seed
``EVAL_SEED_BASE + S * SEEDS_PER_TEST + i``. Training seeds its epochs' resets from
``SeedSequence([seed, epoch])`` (see :func:`stack.policy.train.epoch_seeds`); the test refuses to
run when one of those reset seeds of the checkpoint's run falls among its own.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import gymnasium as gym
import numpy as np
import torch
from numpy.typing import NDArray
from tqdm import tqdm

from stack import cli
from stack.drivers.interface import ArmDriver
from stack.policy.checkpoint import (
    Policy,
    build_actor_critic,
    checkpoint_config,
    env_differences,
    env_record,
    load_checkpoint,
    recorded_env,
)
from stack.policy.config import ObsMode, RewardMode, TrainConfig
from stack.policy.exceptions import CheckpointError, InvalidConfig, PolicyError
from stack.policy.report import PAPER_TRIALS, eval_table, joint_angle_figure, write_gif
from stack.policy.stats import wilson_interval

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "shipped" / "policy.pt"
"""The trained policy that ships with the package; ``python -m stack.policy.experiment --ship`` writes it."""
EVAL_SEED_BASE = 10_000_000
"""First reset seed of the held-out episodes."""
SEEDS_PER_TEST = 1000
"""Reset seeds reserved per test seed: at most this many trials per test."""
POLICY_ROW = "policy"
"""Key of the trained policy's row in results and JSON."""


class Controller(Protocol):
    """What the test runs, as ``stack.policy.baselines`` policies are called: (obs, info) -> action.

    ``obs`` (4, 84, 84) uint8 and the env's ``info`` (after the reset or the last step) in, an action
    (3,) in [-1, 1] out.
    """

    def __call__(self, obs: NDArray[np.uint8], info: Mapping[str, Any]) -> NDArray[np.floating[Any]]: ...


ControllerFactory = Callable[[gym.Env, int], Controller]
"""Makes the controller of one row from the env it will run in and the test seed."""
EnvFactory = Callable[[], gym.Env]
"""Makes the env of the test (``render_mode`` already chosen)."""


class PolicyController:
    """A loaded :class:`Policy` as a :class:`Controller`: the image alone decides (``info`` unused)."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def __call__(self, obs: NDArray[np.uint8], info: Mapping[str, Any]) -> NDArray[np.floating[Any]]:
        return self.policy(obs)


def default_baselines() -> Mapping[str, ControllerFactory]:
    """The random and scripted baselines of ``stack.policy.baselines``, imported late: they load the sim."""
    from stack.policy.baselines import BASELINES

    return BASELINES


@dataclass(frozen=True)
class EvalConfig:
    """The grasp test: which policy, how many held-out episodes, what to write."""

    checkpoint: Path = SHIPPED_CHECKPOINT
    """Checkpoint of the policy (a ``checkpoint.pt`` of ``stack.policy.train``); default: the shipped one."""
    trials: tuple[int, ...] = PAPER_TRIALS
    """Trial counts of the table's columns; each is the first N episodes of one seeded sequence."""
    seed: int = 0
    """Test seed: picks the held-out sequence of episode seeds (see the module docstring)."""
    policy: bool = True
    """Run the checkpoint's policy; ``--no-policy`` runs the baselines alone (no checkpoint needed)."""
    baselines: bool = False
    """Add the random and scripted baselines as rows of the same table, on the same episodes."""
    env_id: str | None = None
    """Gymnasium id of the task; None takes the checkpoint's (``stack/ArmGrasp-v0`` without one)."""
    reward_mode: RewardMode | None = None
    """Reward mode of the env (only the returns depend on it); None takes the checkpoint's."""
    obs_mode: ObsMode | None = None
    """Observation mode of the env; None takes the checkpoint's. It must be the one the policy saw."""
    max_episode_steps: int = 1000
    """Safety cap on an episode's steps in case the env never ends one; a capped episode fails."""
    out: Path | None = Path("runs/evaluate")
    """Folder for ``eval.json``, ``joint_angles.png`` (Figure 4) and ``episode.gif``; None writes nothing."""
    figures: bool = True
    """Draw Figure 4 and the GIF of the first successful episode (into ``out``)."""
    torch_threads: int = 1
    """Threads of torch's CPU kernels; one image per step gains nothing from more (they contend)."""
    gif_size: int = 512
    """Longer side of the GIF's frames [px]: the scene camera and the observation, 256 px each."""
    gif_fps: float = 10.0
    """Frame rate of the GIF [1/s]."""
    json: bool = False
    """Print one JSON object on stdout and nothing else (progress goes to stderr)."""
    progress: bool = True
    """Progress bar per row, on stderr."""

    def __post_init__(self) -> None:
        if not self.trials or min(self.trials) < 1 or max(self.trials) > SEEDS_PER_TEST:
            raise InvalidConfig(
                f"EvalConfig.trials = {self.trials!r}; give one or more counts in 1..{SEEDS_PER_TEST}"
            )
        if self.seed < 0:
            raise InvalidConfig(f"EvalConfig.seed = {self.seed}; test seeds are >= 0")
        if not self.policy and not self.baselines:
            raise InvalidConfig("nothing to evaluate: --no-policy needs --baselines")
        if self.max_episode_steps < 1 or self.torch_threads < 1 or self.gif_size < 16 or self.gif_fps <= 0:
            raise InvalidConfig(
                f"EvalConfig: max_episode_steps = {self.max_episode_steps} (>= 1), torch_threads = "
                f"{self.torch_threads} (>= 1), gif_size = {self.gif_size} (>= 16 px), gif_fps = "
                f"{self.gif_fps} (> 0)"
            )


def episode_seeds(seed: int, trials: int) -> list[int]:
    """Reset seeds of the held-out episodes 0..trials-1 of test seed ``seed``."""
    if not 0 <= trials <= SEEDS_PER_TEST:
        raise PolicyError(f"at most {SEEDS_PER_TEST} trials per test seed, asked for {trials}")
    start = EVAL_SEED_BASE + seed * SEEDS_PER_TEST
    return list(range(start, start + trials))


def check_held_out(train_config: TrainConfig, seeds: Sequence[int]) -> None:
    """Refuse test seeds that the training run of ``train_config`` used for one of its resets.

    Raises:
        PolicyError: naming the shared seeds and how to pick others.
    """
    from stack.policy.train import epoch_seeds

    used = {
        s
        for epoch in range(train_config.epochs)
        for s in epoch_seeds(train_config.seed, epoch, train_config.num_envs)
    }
    shared = sorted(used.intersection(seeds))
    if shared:
        raise PolicyError(
            f"test episodes seeded {shared} were training resets of this checkpoint's run; "
            "pass another --seed so the test stays held out"
        )


def joint_positions(env: gym.Env, info: Mapping[str, Any]) -> NDArray[np.float64] | None:
    """The arm's joint positions [rad] after the last step, or None when the env has no arm to read.

    Taken from ``info["joint_positions"]`` where the env reports them, else from the arm driver the
    task env drives (``env.unwrapped.sim.read_state().positions``, (6,) [rad]), as a real arm's
    joint state would be read.
    """
    value = info.get("joint_positions")
    if value is None:
        driver = getattr(env.unwrapped, "sim", None)
        if not isinstance(driver, ArmDriver):
            return None
        value = driver.read_state().positions
    return np.asarray(value, dtype=np.float64).reshape(-1)


def render_modes(env_id: str) -> list[str]:
    """The ``render_modes`` an env id declares in its metadata (``module:Id`` imports ``module``)."""
    module, _, name = env_id.rpartition(":")
    if module:
        importlib.import_module(module)
    entry_point = gym.spec(name).entry_point
    creator: Any = (
        entry_point if callable(entry_point) else gym.envs.registration.load_env_creator(str(entry_point))
    )
    metadata = getattr(creator, "metadata", {})
    return list(metadata.get("render_modes", [])) if isinstance(metadata, dict) else []


@dataclass(frozen=True, eq=False)
class Episode:
    """One held-out episode."""

    seed: int
    """Reset seed."""
    success: bool
    """``info["is_success"]`` at the episode's end: the object was lifted and held."""
    steps: int
    """Actions taken (env steps) until the episode ended."""
    episode_return: float
    """Sum of the rewards (in the env's reward mode)."""
    final_dis: float
    """``info["dis"]`` at the end [m]; NaN when the env does not report it."""
    ended: str
    """``terminated``, ``truncated`` or ``capped`` (``max_episode_steps`` reached)."""
    joints: NDArray[np.float64] | None = None
    """Joint positions (steps + 1, n_joints) [rad] after the reset and after every step, or None."""

    def to_json(self) -> dict[str, Any]:
        """The episode without its joint trajectory, as JSON values."""
        return {
            "seed": self.seed,
            "success": self.success,
            "steps": self.steps,
            "return": self.episode_return,
            "dis": None if math.isnan(self.final_dis) else self.final_dis,
            "ended": self.ended,
        }


@dataclass(frozen=True)
class RowSummary:
    """The first ``trials`` episodes of one row, summed up."""

    successes: int
    trials: int
    mean_steps: float
    """Mean steps over all the episodes."""
    mean_steps_success: float
    """Mean steps over the successful episodes (NaN without one): the paper's steps used."""
    mean_return: float
    wilson_95: tuple[float, float]
    """95% Wilson interval of the success rate."""

    def to_json(self) -> dict[str, Any]:
        return {
            "successes": self.successes,
            "trials": self.trials,
            "success_rate": self.successes / self.trials,
            "wilson_95": list(self.wilson_95),
            "mean_steps": self.mean_steps,
            "mean_steps_success": _finite_or_none(self.mean_steps_success),
            "mean_return": self.mean_return,
        }


def summarize(episodes: Sequence[Episode], trials: int) -> RowSummary:
    """:class:`RowSummary` of ``episodes[:trials]``."""
    if not 1 <= trials <= len(episodes):
        raise PolicyError(f"cannot summarise {trials} trials from {len(episodes)} episodes")
    head = episodes[:trials]
    successes = sum(e.success for e in head)
    won = [e.steps for e in head if e.success]
    return RowSummary(
        successes=successes,
        trials=trials,
        mean_steps=float(np.mean([e.steps for e in head])),
        mean_steps_success=float(np.mean(won)) if won else math.nan,
        mean_return=float(np.mean([e.episode_return for e in head])),
        wilson_95=wilson_interval(successes, trials),
    )


@dataclass
class Recorder:
    """Keeps the frames of the running episode until one succeeds (then stops recording)."""

    obs_mode: str
    """Observation mode, to show an observation when the env cannot render."""
    frames: list[NDArray[np.uint8]] = field(default_factory=list)
    episode: Episode | None = None
    """The recorded successful episode, once there is one."""
    row: str | None = None
    """Row of the recorded episode."""

    @property
    def active(self) -> bool:
        return self.episode is None

    def capture(self, env: gym.Env, obs: NDArray[np.uint8]) -> None:
        """Append the scene camera's frame (``env.render()``) beside the observation the policy saw."""
        seen = observation_image(obs, self.obs_mode)
        if env.render_mode == "rgb_array":
            scene = np.asarray(env.render(), dtype=np.uint8)
            side = scene.shape[0]
            big = np.asarray(cv2.resize(seen, (side, side), interpolation=cv2.INTER_NEAREST), np.uint8)
            seen = np.concatenate([scene, big], axis=1)
        self.frames.append(seen)

    def finish(self, episode: Episode) -> None:
        if episode.success:
            self.episode = episode
        else:
            self.frames = []


def observation_image(obs: NDArray[np.uint8], obs_mode: str) -> NDArray[np.uint8]:
    """An (84, 84, 3) image of an observation: the RGB channels (``rgbd``), or the newest gray frame."""
    obs = np.asarray(obs)
    if obs_mode == "gray4":
        return np.repeat(obs[-1][:, :, None], 3, axis=2)
    return np.ascontiguousarray(np.moveaxis(obs[:3], 0, -1))


def run_episode(
    controller: Controller,
    env: gym.Env,
    seed: int,
    max_steps: int,
    recorder: Recorder | None = None,
) -> Episode:
    """Run one episode from ``env.reset(seed=seed)`` to its end (or ``max_steps``).

    Raises:
        PolicyError: when the controller's action is not 3 finite numbers.
    """
    obs, info = env.reset(seed=seed)
    frames = recorder if recorder is not None and recorder.active else None
    if frames is not None:
        frames.capture(env, obs)
    first = joint_positions(env, info)
    joints = [first] if first is not None else None
    total, steps, ended = 0.0, 0, "capped"
    while steps < max_steps:
        action = np.asarray(controller(obs, info), dtype=np.float32)
        if action.shape != (3,) or not np.all(np.isfinite(action)):
            raise PolicyError(
                f"the controller returned action {action!r} for episode seed {seed}; it must be 3 finite "
                "numbers in [-1, 1]: check the checkpoint (retrain) or the baseline"
            )
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        steps += 1
        if frames is not None:
            frames.capture(env, obs)
        if joints is not None:
            q = joint_positions(env, info)
            if q is not None:
                joints.append(q)
        if terminated or truncated:
            ended = "terminated" if terminated else "truncated"
            break
    episode = Episode(
        seed=seed,
        success=bool(info.get("is_success", False)) and ended != "capped",
        steps=steps,
        episode_return=total,
        final_dis=float(info.get("dis", math.nan)),
        ended=ended,
        joints=np.stack(joints) if joints else None,
    )
    if frames is not None:
        frames.finish(episode)
    return episode


@dataclass
class EvalReport:
    """Everything one test produced."""

    config: EvalConfig
    env_id: str
    reward_mode: str
    obs_mode: str
    rows: dict[str, list[Episode]]
    """Row name (``policy``, ``random``, ``scripted``) -> its episodes, in seed order."""
    labels: dict[str, str]
    """Row name -> label in the table."""
    checkpoint: Path | None = None
    figures: dict[str, str | None] = field(default_factory=dict)
    """``joint_angles`` and ``gif`` -> written file, or None; ``note`` says why one is missing."""

    def summary(self, row: str, trials: int) -> RowSummary:
        return summarize(self.rows[row], trials)

    def to_json(self) -> dict[str, Any]:
        """One JSON object: the headline (first row, most trials) at top level, then every cell."""
        trials = max(self.config.trials)
        first = next(iter(self.rows))
        seeds = episode_seeds(self.config.seed, trials)
        return {
            "checkpoint": None if self.checkpoint is None else str(self.checkpoint),
            "env_id": self.env_id,
            "reward_mode": self.reward_mode,
            "obs_mode": self.obs_mode,
            "seed": self.config.seed,
            "episode_seeds": [seeds[0], seeds[-1]],
            "row": first,
            **self.summary(first, trials).to_json(),
            "table": {
                name: {str(n): self.summary(name, n).to_json() for n in self.config.trials}
                for name in self.rows
            },
            "labels": self.labels,
            "episodes": {name: [e.to_json() for e in episodes] for name, episodes in self.rows.items()},
            "figures": self.figures,
        }


def format_table(report: EvalReport) -> str:
    """The paper's Table 2 for this test, as a markdown table with a title, the paper's rows below."""
    seeds = episode_seeds(report.config.seed, max(report.config.trials))
    title = (
        f"Grasp successes / trials (mean steps of the successful episodes) on held-out episodes "
        f"{seeds[0]}..{seeds[-1]} (test seed {report.config.seed}), {report.env_id}, obs {report.obs_mode}"
    )
    return title + "\n\n" + eval_table(report.to_json())


def _env_factory(env_id: str, reward_mode: str, obs_mode: str, frames: bool) -> EnvFactory:
    """``gym.make`` of the test env; with ``frames``, in ``rgb_array`` render mode where the env has it."""
    render = frames and "rgb_array" in render_modes(env_id)

    def make() -> gym.Env:
        kwargs: dict[str, Any] = {"reward_mode": reward_mode, "obs_mode": obs_mode}
        if render:
            kwargs["render_mode"] = "rgb_array"
        return gym.make(env_id, **kwargs)

    return make


def evaluate(
    config: EvalConfig,
    make_env: EnvFactory | None = None,
    baselines: Mapping[str, ControllerFactory] | None = None,
) -> EvalReport:
    """Run the grasp test of ``config``.

    Args:
        config: the test.
        make_env: replaces ``gym.make(env_id, reward_mode=..., obs_mode=..., render_mode=...)``
            (tests); it must give the env the policy was trained on.
        baselines: the baseline rows for ``config.baselines``; default :func:`default_baselines`.

    Raises:
        CheckpointError: the checkpoint is missing (the message says how to make one), unreadable
            or does not fit the network.
        PolicyError: test seeds shared with training, or an invalid action.
    """
    torch.set_num_threads(config.torch_threads)
    train_config = TrainConfig()
    controllers: dict[str, ControllerFactory] = {}
    labels: dict[str, str] = {}
    checkpoint: Path | None = None
    trained_env: dict[str, str] | None = None
    if config.policy:
        checkpoint = Path(config.checkpoint)
        policy, train_config = load_for_eval(checkpoint)
        trained_env = policy.env
        controllers[POLICY_ROW] = lambda env, seed: PolicyController(policy)
        labels[POLICY_ROW] = f"PPO {train_config.reward_mode} (seed {train_config.seed})"
    if config.baselines:
        for name, factory in (default_baselines() if baselines is None else baselines).items():
            controllers[name] = factory
            labels[name] = name
    if config.policy and config.obs_mode not in (None, train_config.obs_mode):
        raise PolicyError(
            f"--obs-mode {config.obs_mode} differs from the {train_config.obs_mode!r} observations the "
            f"policy of {checkpoint} was trained on; leave --obs-mode out"
        )
    env_id = config.env_id or train_config.env_id
    reward_mode = config.reward_mode or train_config.reward_mode
    obs_mode = config.obs_mode or train_config.obs_mode
    trials = max(config.trials)
    seeds = episode_seeds(config.seed, trials)
    if config.policy:
        check_held_out(train_config, seeds)

    figures = config.figures and config.out is not None
    env = (make_env or _env_factory(env_id, reward_mode, obs_mode, figures))()
    if config.policy:
        warn_env_changes(trained_env, env_record(env), f"checkpoint {checkpoint}", "testing it in this one")
    recorder = Recorder(obs_mode) if figures else None
    rows: dict[str, list[Episode]] = {}
    try:
        for name, factory in controllers.items():
            controller = factory(env, config.seed)
            episodes = []
            for seed in tqdm(
                seeds, desc=labels[name], disable=not config.progress, file=sys.stderr, leave=False
            ):
                # Figure 4 and the GIF show the first successful episode, of the policy where it has one.
                episodes.append(run_episode(controller, env, seed, config.max_episode_steps, recorder))
                if recorder is not None and recorder.episode is not None and recorder.row is None:
                    recorder.row = name
            rows[name] = episodes
    finally:
        env.close()
    report = EvalReport(config, env_id, reward_mode, obs_mode, rows, labels, checkpoint)
    if config.out is not None:
        write_outputs(report, recorder, Path(config.out))
    return report


def warn_env_changes(
    trained: dict[str, str] | None, now: dict[str, str] | None, what: str, consequence: str
) -> None:
    """Say on stderr which env settings differ from those a policy was ``trained`` in.

    A camera moved, another action scale: a policy learns its env, and acts on another's frames blindly.
    """
    changes = env_differences(trained, now)
    if changes:
        print(
            f"warning: {what} was trained in an env with other settings ({changes}); {consequence}",
            file=sys.stderr,
        )


def load_for_eval(path: Path) -> tuple[Policy, TrainConfig]:
    """The checkpoint's deterministic policy and its training config.

    Raises:
        CheckpointError: for a missing file (saying how to train or ship one) and as
            :func:`stack.policy.checkpoint.load_checkpoint` for a damaged one.
    """
    path = Path(path)
    if not path.is_file():
        hint = (
            "the shipped policy is missing: train and ship it with `python -m stack.policy.experiment "
            f"--ship` (it writes {SHIPPED_CHECKPOINT}), or"
            if path.resolve() == SHIPPED_CHECKPOINT
            else "check the path, or"
        )
        raise CheckpointError(
            f"no checkpoint at {path}; {hint} pass --checkpoint runs/<run>/checkpoint.pt of a run of "
            "`python -m stack.policy.train`"
        )
    payload = load_checkpoint(path, "load")
    return Policy(build_actor_critic(payload, path), recorded_env(payload, path)), checkpoint_config(payload)


def write_outputs(report: EvalReport, recorder: Recorder | None, out: Path) -> None:
    """Write ``eval.json`` and, given a recorded successful episode, Figure 4 and the GIF into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("joint_angles.png", "episode.gif"):  # an earlier test's, which this one may not redraw
        (out / stale).unlink(missing_ok=True)
    figures: dict[str, str | None] = {
        "joint_angles": None,
        "gif": None,
        "row": None if recorder is None else recorder.row,
        "note": None,
    }
    if recorder is not None and recorder.episode is not None:
        episode = recorder.episode
        label = report.labels[recorder.row or next(iter(report.rows))]
        title = f"{label}: joint angles, episode seed {episode.seed} ({episode.steps} steps)"
        if episode.joints is not None:
            figures["joint_angles"] = str(joint_angle_figure(episode.joints, out / "joint_angles.png", title))
        else:
            figures["note"] = f"{report.env_id} reports no joint positions: no joint-angle figure"
        gif = write_gif(recorder.frames, out / "episode.gif", report.config.gif_size, report.config.gif_fps)
        figures["gif"] = str(gif)
    elif recorder is not None:
        figures["note"] = "no successful episode: no joint-angle figure and no GIF"
    report.figures = figures
    (out / "eval.json").write_text(json.dumps(report.to_json(), indent=2) + "\n")


def _finite_or_none(value: float) -> float | None:
    return None if math.isnan(value) else value


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m stack.policy.evaluate``; returns the exit status."""
    import tyro

    config = tyro.cli(
        EvalConfig,
        args=list(sys.argv[1:] if argv is None else argv),
        prog="python -m stack.policy.evaluate",
        description=(
            "The paper's grasp test (Table 2) on held-out seeds: the shipped policy by default, "
            "--checkpoint for another, --baselines adds the random and scripted rows; --json prints "
            "one JSON object."
        ),
    )
    stdout = sys.stdout
    try:
        # With --json nothing but the object may reach stdout, whatever the env prints.
        with contextlib.redirect_stdout(sys.stderr) if config.json else contextlib.nullcontext():
            report = evaluate(config)
    except PolicyError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if config.json:
        stdout.write(json.dumps(report.to_json()) + "\n")
    else:
        print(format_table(report))
        for key in ("joint_angles", "gif", "note"):
            if report.figures.get(key):
                print(f"{key}: {report.figures[key]}")
    return 0


if __name__ == "__main__":
    cli.run(main)
