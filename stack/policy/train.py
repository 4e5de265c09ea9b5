"""PPO training loop and its command line: ``python -m stack.policy.train --help``.

Each epoch resets every env with a seed drawn from (seed, epoch), collects ``steps_per_epoch``
steps (``--rollout``: each env its share in its own process, or all envs in lockstep; the same
numbers), bootstraps the open episodes with the critic's value, updates once, logs one row (CSV and
TensorBoard) and writes the checkpoint. Because an epoch depends only on the checkpointed state and
on (seed, epoch), ``--resume`` after a kill gives the same parameters, bit for bit, as a run that was
never killed. At the end the reward curve is drawn to ``reward_curve.png``.

Outputs in ``out_dir``: ``checkpoint.pt``, ``progress.csv``, ``tb/``, ``config.json``, ``reward_curve.png``.
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import fcntl
import json
import math
import os
import random
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from stack import cli
from stack.policy.checkpoint import (
    FORMAT,
    VERSION,
    build_actor_critic,
    check_compatible,
    checkpoint_config,
    env_differences,
    env_record,
    load_checkpoint,
    load_state,
    recorded_env,
    recorded_update_dtype,
    restore_rng,
    rng_state,
    save_checkpoint,
)
from stack.policy.config import TrainConfig, config_to_dict, get_preset
from stack.policy.exceptions import CheckpointError, PolicyError
from stack.policy.networks import ACT_DIM, OBS_SHAPE, ActorCritic
from stack.policy.ppo import PPO, UPDATE_DTYPES, PPOBuffer, dtype_name, native_bf16, update_dtype
from stack.policy.rollout import PolicyCopy, Trajectory, collect, collect_with_copy
from stack.policy.vector import make_vector_env

EnvFactory = Callable[[], gym.Env]
"""Makes one environment with Box(-1, 1, (3,)) actions and (4, 84, 84) uint8 observations."""

CHECKPOINT = "checkpoint.pt"
LOG_CSV = "progress.csv"
REWARD_CURVE = "reward_curve.png"
LOG_FIELDS = (
    "epoch",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "length_mean",
    "success_rate",
    "start_near",
    "loss_pi",
    "loss_v",
    "delta_loss_pi",
    "delta_loss_v",
    "kl",
    "entropy",
    "clipfrac",
    "pi_steps",
    "v_steps",
    "stopped_early",
    "rollout_s",
    "update_s",
    "steps_per_s",
    "time_s",
)
"""Columns of ``progress.csv``; one row per epoch. Returns over the episodes that ended in the epoch."""
TIME_FIELDS = ("rollout_s", "update_s", "steps_per_s", "time_s")
"""Columns that measure wall time and so differ between otherwise identical runs."""


def tune_allocator() -> None:
    """Keep freed memory in the process (glibc): big tensors are then reused instead of re-mapped.

    Every full-batch step allocates some hundred MB of activations; returning them to the kernel and
    faulting them in again costs about a third of a step. No effect where glibc is absent.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    m_trim_threshold, m_mmap_max = -1, -4
    libc.mallopt(m_mmap_max, 0)
    libc.mallopt(m_trim_threshold, 2**31 - 1)


def make_env_factory(config: TrainConfig) -> EnvFactory:
    """``gym.make(config.env_id, reward_mode=..., obs_mode=...)`` as a factory.

    ``import stack`` registers ``stack/ArmGrasp-v0``; an id ``module:Id`` imports ``module`` first.
    """

    def make() -> gym.Env:
        return gym.make(config.env_id, reward_mode=config.reward_mode, obs_mode=config.obs_mode)

    return make


def check_spaces(observation_space: gym.Space, action_space: gym.Space, env_id: str) -> None:
    """Refuse an env whose spaces are not the task's: (4, 84, 84) uint8 in, Box(-1, 1, (3,)) out."""
    obs_ok = (
        isinstance(observation_space, gym.spaces.Box)
        and observation_space.shape == OBS_SHAPE
        and observation_space.dtype == np.uint8
    )
    act_ok = (
        isinstance(action_space, gym.spaces.Box)
        and action_space.shape == (ACT_DIM,)
        and np.all(action_space.low == -1.0)
        and np.all(action_space.high == 1.0)
    )
    if not (obs_ok and act_ok):
        raise PolicyError(
            f"env {env_id!r} has observation space {observation_space} and action space {action_space}; "
            f"the trainer needs Box(0, 255, {OBS_SHAPE}, uint8) observations and Box(-1, 1, ({ACT_DIM},)) "
            "actions: pass --env-id of such an env"
        )


class EnvStep(NamedTuple):
    """One step of all envs; ``final_obs`` and ``success`` are meaningful where the episode ended."""

    obs: np.ndarray
    """(n, 4, 84, 84) uint8, the next observations (the first of a new episode where one ended)."""
    reward: np.ndarray
    """(n,) float."""
    terminated: np.ndarray
    """(n,) bool: the episode ended in a terminal state (no bootstrap)."""
    truncated: np.ndarray
    """(n,) bool: the episode was cut off (bootstrap with V(final_obs))."""
    final_obs: np.ndarray
    """(n, 4, 84, 84) uint8, the last observation of each ended episode."""
    success: np.ndarray
    """(n,) bool, ``info["is_success"]`` at the end of each ended episode."""


class SingleEnv:
    """One env, stepped in this process; resets itself when an episode ends."""

    def __init__(self, make_env: EnvFactory) -> None:
        self.env = make_env()
        self.first = self.env
        """Env 0 (the only one)."""
        self.num_envs = 1
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space

    def reset(self, seeds: Sequence[int], options: dict[str, Any] | None = None) -> np.ndarray:
        obs, _ = self.env.reset(seed=int(seeds[0]), options=options)
        return np.asarray(obs)[None]

    def step(self, actions: np.ndarray) -> EnvStep:
        obs, reward, terminated, truncated, info = self.env.step(actions[0])
        final_obs = np.asarray(obs)[None]
        success = bool(info.get("is_success", False))
        if terminated or truncated:
            obs, _ = self.env.reset()
        return EnvStep(
            obs=np.asarray(obs)[None],
            reward=np.array([reward], dtype=np.float64),
            terminated=np.array([terminated]),
            truncated=np.array([truncated]),
            final_obs=final_obs,
            success=np.array([success]),
        )

    def close(self) -> None:
        self.env.close()


class VectorEnvs:
    """``num_envs`` envs: env 0 in this process, the others in workers (``InlineVectorEnv``)."""

    def __init__(self, make_env: EnvFactory, num_envs: int) -> None:
        # Only the success flag crosses the pipes: the parent gathers every info entry while the
        # workers wait.
        self.envs = make_vector_env(make_env, num_envs, info_keys=("is_success",))
        self.first = self.envs.env
        """Env 0, the one in this process."""
        self.num_envs = num_envs
        self.observation_space = self.envs.single_observation_space
        self.action_space = self.envs.single_action_space

    def reset(self, seeds: Sequence[int], options: dict[str, Any] | None = None) -> np.ndarray:
        obs, _ = self.envs.reset(seed=[int(s) for s in seeds], options=options)
        return np.asarray(obs)

    def step(self, actions: np.ndarray) -> EnvStep:
        obs, reward, terminated, truncated, info = self.envs.step(actions)
        obs = np.asarray(obs)
        final_obs = obs.copy()
        success = np.zeros(self.num_envs, dtype=bool)
        ended = info.get("_final_obs", np.zeros(self.num_envs, dtype=bool))
        final_info = info.get("final_info", {})
        for i in np.flatnonzero(ended):
            final_obs[i] = info["final_obs"][i]
            if final_info.get("_is_success", np.zeros(self.num_envs, dtype=bool))[i]:
                success[i] = bool(final_info["is_success"][i])
        return EnvStep(obs, np.asarray(reward, dtype=np.float64), terminated, truncated, final_obs, success)

    def call_each(self, calls: Sequence[Callable[[gym.Env], Any]]) -> list[Any]:
        """``calls[i](env i)`` for every env at once (``InlineVectorEnv.call_each``)."""
        return self.envs.call_each(calls)

    def close(self) -> None:
        self.envs.close()


Step = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, EnvStep]
"""One step of a rollout: the observations, the sampled actions, their values and log-probabilities,
and what the envs did."""


def rollout_mode(config: TrainConfig) -> str:
    """``config.rollout`` with ``auto`` resolved: ``per_env`` or ``lockstep`` (one env: lockstep)."""
    if config.num_envs == 1:
        return "lockstep"
    if config.rollout != "auto":
        return config.rollout
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return "per_env" if config.num_envs <= cores else "lockstep"


def trajectory_steps(trajectories: Sequence[Trajectory]) -> Iterator[Step]:
    """The per-env trajectories as the steps of a lockstep rollout, in order."""
    steps = len(trajectories[0].reward)
    for t in range(steps):
        obs = np.stack([tr.obs[t] for tr in trajectories])
        nxt = np.stack([tr.obs[t + 1] if t + 1 < steps else tr.last_obs for tr in trajectories])
        final_obs = nxt  # read only where an episode ended
        if any(t in tr.final_obs for tr in trajectories):
            final_obs = np.stack([tr.final_obs.get(t, nxt[i]) for i, tr in enumerate(trajectories)])
        yield (
            obs,
            np.stack([tr.action[t] for tr in trajectories]),
            np.array([tr.value[t] for tr in trajectories], dtype=np.float32),
            np.array([tr.logp[t] for tr in trajectories], dtype=np.float32),
            EnvStep(
                obs=nxt,
                reward=np.array([tr.reward[t] for tr in trajectories], dtype=np.float64),
                terminated=np.array([tr.terminated[t] for tr in trajectories]),
                truncated=np.array([tr.truncated[t] for tr in trajectories]),
                final_obs=final_obs,
                success=np.array([tr.success[t] for tr in trajectories]),
            ),
        )


def start_near_probability(config: TrainConfig, epoch: int) -> float | None:
    """The curriculum's chance that an episode of ``epoch`` (from 0) starts near the object.

    It falls linearly from 1 at the first epoch to 0 at ``config.curriculum_epochs`` and stays 0;
    None without a curriculum, where the envs are reset as they always were.
    """
    if config.curriculum_epochs == 0:
        return None
    return max(0.0, 1.0 - epoch / config.curriculum_epochs)


def epoch_seeds(seed: int, epoch: int, num_envs: int) -> list[int]:
    """Reset seeds of the envs at the start of ``epoch``, a pure function of (seed, epoch)."""
    return [int(s) for s in np.random.SeedSequence([seed, epoch]).generate_state(num_envs)]


@contextlib.contextmanager
def _only_writer(out_dir: Path) -> Iterator[None]:
    """Hold ``out_dir``'s lock for a run: a second trainer on the same folder is refused, not interleaved.

    A POSIX lock (``lockf``) belongs to this process alone: forked env workers do not inherit it, so
    it goes with the trainer, however the trainer ends.
    """
    with open(out_dir / ".lock", "w") as lock:
        try:
            fcntl.lockf(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except (BlockingIOError, PermissionError):  # EAGAIN or EACCES: another process holds it
            raise PolicyError(
                f"another training run is writing to {out_dir}; wait for it to end (or stop it), or "
                "choose another --out-dir"
            ) from None
        yield


class RunLog:
    """Per-epoch rows to ``progress.csv`` (rewritten whole, atomically) and TensorBoard scalars."""

    def __init__(self, out_dir: Path, rows: list[dict[str, Any]], tensorboard: bool) -> None:
        self.out_dir = out_dir
        self.rows = rows
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step drops events a killed run wrote after its last checkpoint (or before its first).
            self.writer = SummaryWriter(str(out_dir / "tb"), purge_step=len(rows) + 1)

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        tmp = self.out_dir / f".{LOG_CSV}.tmp-{os.getpid()}"
        with open(tmp, "w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=LOG_FIELDS)
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.out_dir / LOG_CSV)
        if self.writer is not None:
            for key in LOG_FIELDS[1:]:
                value = float(row[key])
                if math.isfinite(value):
                    self.writer.add_scalar(f"train/{key}", value, global_step=int(row["epoch"]))
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


@dataclass
class TrainResult:
    """What :func:`train` leaves behind."""

    out_dir: Path
    """The run's folder."""
    ac: ActorCritic
    """The trained networks."""
    rows: list[dict[str, Any]] = field(default_factory=list)
    """Per-epoch log rows (the columns of ``LOG_FIELDS``)."""

    @property
    def checkpoint(self) -> Path:
        return self.out_dir / CHECKPOINT


class Trainer:
    """PPO on one env factory; ``run()`` trains from the start or from ``out_dir``'s checkpoint."""

    def __init__(self, config: TrainConfig, make_env: EnvFactory | None = None) -> None:
        self.config = config
        self.make_env = make_env or make_env_factory(config)
        self.out_dir = Path(config.out_dir)
        self.checkpoint_path = self.out_dir / CHECKPOINT
        seeds = np.random.SeedSequence(config.seed).generate_state(4)
        random.seed(int(seeds[0]))
        torch.manual_seed(int(seeds[1]))
        self.sampler = torch.Generator().manual_seed(int(seeds[2]))
        self.ac = ActorCritic(OBS_SHAPE, ACT_DIM, config.net, seed=config.seed)
        self.ppo = PPO(self.ac, config.ppo)
        self.start_epoch = 0
        self.rows: list[dict[str, Any]] = []
        self.env: dict[str, str] | None = None
        """The env's settings, kept in each checkpoint (``env_record``); None for an env without them."""
        if config.resume:
            self._resume()
        elif self.checkpoint_path.exists():
            raise PolicyError(
                f"{self.checkpoint_path} exists from an earlier run; pass --resume to continue it, or "
                "choose another --out-dir"
            )
        elif config.init_from is not None:
            self._warm_start(Path(config.init_from))

    def _warm_start(self, path: Path) -> None:
        payload = load_checkpoint(path, "init_from")
        stored = checkpoint_config(payload).net
        if stored != self.config.net:
            raise CheckpointError(
                f"--init-from {path}: its networks ({stored}) differ from this run's ({self.config.net}); "
                "warm-start from a checkpoint with the same --net.* options"
            )
        load_state(self.ac, payload["model"], path)

    def _resume(self) -> None:
        payload = load_checkpoint(self.checkpoint_path)
        check_compatible(payload, self.config, self.checkpoint_path)
        load_state(self.ac, payload["model"], self.checkpoint_path)
        recorded = recorded_update_dtype(payload, self.checkpoint_path)
        if recorded is not None and self.config.ppo.precision == "auto":
            # auto resolves per CPU; the run goes on as it began, wherever it is resumed.
            self.ppo.dtype = UPDATE_DTYPES[recorded]
        load_state(self.ppo.pi_optimizer, payload["pi_optimizer"], self.checkpoint_path)
        load_state(self.ppo.v_optimizer, payload["v_optimizer"], self.checkpoint_path)
        restore_rng(payload["rng"], self.sampler)
        self.env = recorded_env(payload, self.checkpoint_path)
        self.start_epoch = int(payload["epoch"])
        self.rows = [dict(row) for row in payload["log_rows"]]

    def describe(self) -> str:
        """One line on what this run does, for its log: schedule, envs and the updates' number format."""
        config, dtype, native = self.config, dtype_name(self.ppo.dtype), native_bf16()
        if config.ppo.precision != "auto":
            why = f"--ppo.precision {config.ppo.precision}"
        elif self.start_epoch and self.ppo.dtype != update_dtype("auto"):
            why = "as the checkpoint's run began; auto means another format on this CPU"
        else:
            why = "this CPU runs bf16 natively" if native else "this CPU has no native bf16"
        if self.ppo.dtype == torch.bfloat16 and not native:
            why += "; emulated here, several times slower than float32"
        start = f", resuming after epoch {self.start_epoch}" if self.start_epoch else ""
        envs = f"{config.num_envs} envs ({rollout_mode(config)})" if config.num_envs > 1 else "1 env"
        return (
            f"training {config.env_id} ({config.reward_mode}, seed {config.seed}, preset {config.preset}): "
            f"{config.epochs} epochs x {config.steps_per_epoch} steps, {envs}{start}; "
            f"updates in {dtype} ({why})"
        )

    def run(self) -> TrainResult:
        """Train the remaining epochs; returns the log rows and the networks."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with _only_writer(self.out_dir):
            return self._run()

    def _run(self) -> TrainResult:
        config = self.config
        described = {**config_to_dict(config), "update_dtype": dtype_name(self.ppo.dtype)}
        (self.out_dir / "config.json").write_text(json.dumps(described, indent=2) + "\n")
        envs = (
            SingleEnv(self.make_env) if config.num_envs == 1 else VectorEnvs(self.make_env, config.num_envs)
        )
        log = RunLog(self.out_dir, self.rows, config.tensorboard)
        steps = config.steps_per_epoch
        bar = tqdm(
            total=config.epochs * steps,
            initial=self.start_epoch * steps,
            unit="step",
            disable=not config.progress,
            dynamic_ncols=True,
        )
        try:
            check_spaces(envs.observation_space, envs.action_space, config.env_id)
            self._check_env(env_record(envs.first))
            buffer = PPOBuffer(
                OBS_SHAPE, ACT_DIM, steps // envs.num_envs, envs.num_envs, config.ppo.gamma, config.ppo.lam
            )
            elapsed = float(self.rows[-1]["time_s"]) if self.rows else 0.0
            for epoch in range(self.start_epoch, config.epochs):
                row = self._epoch(epoch, envs, buffer, bar)
                elapsed += row["rollout_s"] + row["update_s"]
                row["time_s"] = elapsed
                log.add(row)
                self._save(epoch + 1)
                bar.set_postfix(
                    ret=f"{row['return_mean']:.2f}",
                    success=f"{row['success_rate']:.2f}",
                    sps=f"{row['steps_per_s']:.0f}",
                )
        finally:
            bar.close()
            log.close()
            envs.close()
        if self.rows:
            from stack.policy.plots import plot_reward_curve  # matplotlib only when drawing

            title = f"PPO {config.env_id} ({config.reward_mode}, seed {config.seed})"
            plot_reward_curve(self.rows, self.out_dir / REWARD_CURVE, title=title)
        return TrainResult(self.out_dir, self.ac, self.rows)

    def _epoch(
        self, epoch: int, envs: SingleEnv | VectorEnvs, buffer: PPOBuffer, bar: tqdm
    ) -> dict[str, Any]:
        """Collect one epoch's steps and update; returns the epoch's log row (without ``time_s``)."""
        config = self.config
        n = envs.num_envs
        start = time.perf_counter()
        start_near = start_near_probability(config, epoch)
        options = None if start_near is None else {"start_near_probability": start_near}
        seeds = epoch_seeds(config.seed, epoch, n)
        ep_ret, ep_len = np.zeros(n), np.zeros(n, dtype=np.int64)
        returns: list[float] = []
        lengths: list[int] = []
        successes: list[bool] = []
        self.ac.eval()
        torch.set_num_threads(config.rollout_threads)
        bar.set_description(f"epoch {epoch + 1} rollout")
        if isinstance(envs, VectorEnvs) and rollout_mode(config) == "per_env":
            steps = trajectory_steps(self._per_env(envs, seeds, options, buffer.size, bar))
        else:
            steps = self._lockstep(envs, seeds, options, buffer.size, bar)
        obs = np.empty(0)
        for obs, action, value, logp, result in steps:
            buffer.store(obs, action, result.reward, value, logp)
            ep_ret += result.reward
            ep_len += 1
            ended: list[int] = np.flatnonzero(result.terminated | result.truncated).tolist()
            if ended:
                # A terminal state is worth 0; a cut-off episode is worth V(its last observation).
                cut = [i for i in ended if not result.terminated[i]]
                last = dict.fromkeys(ended, 0.0)
                if cut:
                    values = self.ac.value(torch.from_numpy(result.final_obs[cut]))
                    last.update(zip(cut, values.tolist(), strict=True))
                for i in ended:
                    buffer.finish_path(i, last[i])
                    returns.append(float(ep_ret[i]))
                    lengths.append(int(ep_len[i]))
                    successes.append(bool(result.success[i]))
                    ep_ret[i], ep_len[i] = 0.0, 0
            obs = result.obs
        open_paths = [i for i in range(n) if buffer.path_start[i] < buffer.ptr]
        if open_paths:
            values = self.ac.value(torch.from_numpy(obs[open_paths]))
            for i, v in zip(open_paths, values.tolist(), strict=True):
                buffer.finish_path(i, v)
        rollout_s = time.perf_counter() - start

        start = time.perf_counter()
        bar.set_description(f"epoch {epoch + 1} update")  # the bar stands still while the networks learn
        self.ac.train()
        torch.set_num_threads(config.torch_threads)
        stats = self.ppo.update(buffer.get(), self.sampler)
        update_s = time.perf_counter() - start

        r = np.asarray(returns, dtype=np.float64)
        nan = math.nan
        return {
            "epoch": epoch + 1,
            "env_steps": (epoch + 1) * config.steps_per_epoch,
            "episodes": len(returns),
            "return_mean": float(r.mean()) if r.size else nan,
            "return_std": float(r.std()) if r.size else nan,
            "return_min": float(r.min()) if r.size else nan,
            "return_max": float(r.max()) if r.size else nan,
            "length_mean": float(np.mean(lengths)) if lengths else nan,
            "success_rate": float(np.mean(successes)) if successes else nan,
            "start_near": start_near or 0.0,
            "loss_pi": stats.loss_pi,
            "loss_v": stats.loss_v,
            "delta_loss_pi": stats.delta_loss_pi,
            "delta_loss_v": stats.delta_loss_v,
            "kl": stats.kl,
            "entropy": stats.entropy,
            "clipfrac": stats.clipfrac,
            "pi_steps": stats.pi_steps,
            "v_steps": stats.v_steps,
            "stopped_early": int(stats.stopped_early),
            "rollout_s": rollout_s,
            "update_s": update_s,
            "steps_per_s": config.steps_per_epoch / (rollout_s + update_s),
        }

    def _lockstep(
        self,
        envs: SingleEnv | VectorEnvs,
        seeds: list[int],
        options: dict[str, Any] | None,
        steps: int,
        bar: tqdm,
    ) -> Iterator[Step]:
        """The rollout's steps, all envs at once: one batched policy step, then every env steps."""
        obs = envs.reset(seeds, options)
        for _ in range(steps):
            action, value, logp = self.ac.step(torch.from_numpy(obs), self.sampler)
            action_np = action.numpy()
            # The env gets the clipped action; the buffer keeps the sample, whose logp was computed.
            result = envs.step(np.clip(action_np, -1.0, 1.0))
            yield obs, action_np, value.numpy(), logp.numpy(), result
            obs = result.obs
            bar.update(envs.num_envs)

    def _per_env(
        self, envs: VectorEnvs, seeds: list[int], options: dict[str, Any] | None, steps: int, bar: tqdm
    ) -> list[Trajectory]:
        """Every env's trajectory, each collected in its own process (``stack.policy.rollout``)."""
        n = envs.num_envs
        common: dict[str, Any] = {"steps": steps, "num_envs": n, "options": options}
        copy = PolicyCopy.of(self.ac, self.sampler)
        here = partial(
            collect,
            ac=self.ac,
            sampler=self.sampler,
            index=0,
            seed=seeds[0],
            on_step=lambda: bar.update(n),
            **common,
        )
        there = [
            partial(
                collect_with_copy,
                policy=copy,
                threads=self.config.rollout_threads,
                index=i,
                seed=seeds[i],
                **common,
            )
            for i in range(1, n)
        ]
        return envs.call_each([here, *there])

    def _save(self, epochs_done: int) -> None:
        save_checkpoint(
            self.checkpoint_path,
            {
                "format": FORMAT,
                "version": VERSION,
                "config": config_to_dict(self.config),
                "obs_shape": list(OBS_SHAPE),
                "act_dim": ACT_DIM,
                "epoch": epochs_done,
                "model": self.ac.state_dict(),
                "pi_optimizer": self.ppo.pi_optimizer.state_dict(),
                "v_optimizer": self.ppo.v_optimizer.state_dict(),
                "rng": rng_state(self.sampler),
                "log_rows": self.rows,
                "update_dtype": dtype_name(self.ppo.dtype),
                "env": self.env,
            },
        )

    def _check_env(self, now: dict[str, str] | None) -> None:
        """Keep the env's settings for the checkpoint; refuse to resume a run in an env with others."""
        changes = env_differences(self.env, now) if self.start_epoch else ""
        if changes:
            raise CheckpointError(
                f"{self.checkpoint_path} was trained in an env with other settings ({changes}); resuming "
                "it here would not give the unbroken run's result. Resume it with the code it began "
                "with, or start a new run from its networks with --init-from"
            )
        self.env = now


def train(config: TrainConfig, make_env: EnvFactory | None = None) -> TrainResult:
    """Train with ``config``; ``make_env`` replaces ``gym.make(config.env_id, ...)`` (tests, benchmarks).

    Sets torch's thread count (``rollout_threads`` while stepping, ``torch_threads`` while updating)
    and restores the caller's afterwards.
    """
    threads = torch.get_num_threads()
    try:
        return Trainer(config, make_env).run()
    finally:
        torch.set_num_threads(threads)


def load_trained(path: Path) -> ActorCritic:
    """The :class:`ActorCritic` of a checkpoint (for evaluation); see also ``load_policy``."""
    path = Path(path)
    return build_actor_critic(load_checkpoint(path, "load"), path)


def _preset_name(args: Sequence[str]) -> str:
    """The value of ``--preset`` in ``args`` (default ``paper``), read before the full parse."""
    for i, arg in enumerate(args):
        if arg == "--preset" and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith("--preset="):
            return arg.split("=", 1)[1]
    return "paper"


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    """The :class:`TrainConfig` of a command line; ``--preset`` picks the defaults of all other options."""
    import tyro

    args = list(sys.argv[1:] if argv is None else argv)
    return tyro.cli(
        TrainConfig,
        default=get_preset(_preset_name(args)),
        args=args,
        prog="python -m stack.policy.train",
        description=(
            "Train the CNN PPO policy (Spinning Up's PPO-Clip; the paper's schedule by default). "
            "--preset picks the defaults of every other option; --resume continues a killed run "
            "from out_dir/checkpoint.pt with the same result as an unbroken run."
        ),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m stack.policy.train``; returns the exit status."""
    trainer: Trainer | None = None
    try:
        config = parse_args(argv)
        tune_allocator()
        trainer = Trainer(config)
        print(trainer.describe(), file=sys.stderr)
        result = trainer.run()
    except PolicyError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        done = len(trainer.rows) if trainer is not None else 0
        kept = f"epoch {done}'s checkpoint is {trainer.checkpoint_path}; " if trainer and done else ""
        print(f"\ninterrupted; {kept}the same command with --resume continues it", file=sys.stderr)
        return 130
    last = result.rows[-1] if result.rows else {}
    print(
        f"trained {len(result.rows)} epochs; last mean return {last.get('return_mean', math.nan):.3f}, "
        f"success rate {last.get('success_rate', math.nan):.2f}; outputs in {result.out_dir}"
    )
    return 0


if __name__ == "__main__":
    cli.run(main)
