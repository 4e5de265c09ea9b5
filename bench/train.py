"""Training throughput: this stack's PPO trainer against Stable-Baselines3's PPO (CnnPolicy).

Both train on the same env for about the same number of env steps (ours whole epochs of 4000, SB3
whole rollouts of 2048 per env; both counts are printed), one after the other in this process: ours
with the paper's preset (full-batch 80 + 80 steps per epoch of 4000, early stop on KL) and with the
``minibatch`` preset (10 + 10 passes of minibatches of 500), SB3 with its PPO defaults (2048 steps
per rollout, 10 epochs of minibatches of 64, one NatureCNN shared by actor and critic). Throughput is
env steps per second of wall time, from building the envs and networks to closing the envs, updates
included, for both. Both update on ``--threads`` torch threads; while stepping the envs ours runs
its policy on one thread (``TrainConfig.rollout_threads``, training's default) and SB3 on all of
them (its default). Ours runs in its default update precision (``auto``: bf16 autocast where oneDNN
has it) and, for comparison in the same run, in float32.

Each side's time is split into stepping the envs (rollouts, the policy's actions included) and the
rest (updates, setup): a policy that has learned to grasp makes the env's steps dearer (the grasp
is simulated inside one step), so where one side learns and the other does not, their rollouts
differ in work. ``--rounds N`` runs ours and SB3 N times, alternating which goes first, and reports
each round's ratio and their median (the machine's load may change between the two).

The paper's schedule runs every image through a network about 100 times per epoch (the policy
steps before the KL stop plus 80 value steps); SB3's defaults run each image 10 times through a
larger network. The ratio therefore depends on how the env's own step time compares with these.

Before that, it times one full-batch gradient step (forward, backward, Adam) of the critic on 4000
images for three CNN sizes in float32 (and in bf16 where the CPU has it natively), the measurement
behind ``NetworkConfig``'s default channels, and projects the paper's whole schedule (50 epochs of
4000 steps) from the measured epochs. ``--channels`` runs ours with other conv channels.

With ``--steps 200000`` both trainers run the paper's whole schedule (50 epochs of 4000 steps),
which is what the 2x goal is about; ``--no-variants`` then leaves out the float32 and ``minibatch``
runs (with ``--num-envs 2``, ours takes about 16 min here and SB3 27).

The env is ``stack/ArmGrasp-v0`` in training's default reward and observation modes (what
``python -m stack.policy.train`` trains on; ``--reward-mode`` picks another reward) when it is
registered (``--env auto``, the default), or a dummy 84x84x4 env (random images, 100-step
episodes) with ``--env dummy``.

    python bench/train.py            # table
    python bench/train.py --json     # one JSON object
    python bench/train.py --num-envs 2 --steps 200000 --no-variants   # the whole schedule
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

# Runnable as `python bench/train.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import stack  # noqa: F401 (registers stack/ArmGrasp-v0 where the env exists)
from stack.policy.config import NetworkConfig, Precision, RewardMode, TrainConfig, get_preset
from stack.policy.exceptions import InvalidConfig
from stack.policy.networks import OBS_SHAPE, ActorCritic, preprocess
from stack.policy.ppo import PPO, update_dtype
from stack.policy.rewards import REWARDS
from stack.policy.train import make_env_factory, rollout_mode, train, tune_allocator

ARM_ENV = "stack/ArmGrasp-v0"
PAPER_EPOCHS, PAPER_STEPS = 50, 4000
SIZES: dict[str, NetworkConfig] = {
    "nature": NetworkConfig(channels=(32, 64, 64), kernels=(8, 4, 3), strides=(4, 2, 1), hidden=512),
    "small": NetworkConfig(channels=(16, 32, 32), kernels=(8, 4, 3), strides=(4, 2, 1)),
    "ours": NetworkConfig(),
}


class DummyImageEnv(gym.Env):
    """Random (4, 84, 84) uint8 images, Box(-1, 1, (3,)) actions, random rewards, 100-step episodes."""

    def __init__(self, reward_mode: str = "hierarchical", obs_mode: str = "rgbd") -> None:
        self.observation_space = gym.spaces.Box(0, 255, OBS_SHAPE, dtype=np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        self.steps += 1
        truncated = self.steps >= 100
        return self._obs(), float(self.np_random.normal()), False, truncated, {"is_success": False}

    def _obs(self) -> np.ndarray:
        return self.np_random.integers(0, 256, size=OBS_SHAPE, dtype=np.uint8)


def time_full_batch_step(cfg: NetworkConfig, batch: int, repeats: int, precision: Precision) -> float:
    """Median wall time [s] of one critic step (forward, backward, Adam) on ``batch`` images."""
    ac = ActorCritic(cfg=cfg)
    ppo = PPO(ac, dataclasses.replace(TrainConfig().ppo, precision=precision))
    obs = torch.randint(
        0, 256, (batch, *OBS_SHAPE), dtype=torch.uint8, generator=torch.Generator().manual_seed(0)
    )
    x = preprocess(obs, dtype=ppo.dtype)
    ret = torch.zeros(batch)
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        ppo.v_optimizer.zero_grad()
        ppo.loss_v(x, ret).backward()
        ppo.v_optimizer.step()
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])  # the first step also allocates


def run_ours(
    env_id: str,
    make_env: Any,
    reward_mode: RewardMode,
    steps: int,
    seed: int,
    threads: int,
    num_envs: int,
    preset: str,
    precision: Precision = "auto",
    progress: bool = False,
    channels: tuple[int, int, int] | None = None,
) -> dict[str, Any]:
    """Our trainer with ``preset`` in ``precision``, ``steps`` env steps (whole epochs of 4000).

    ``channels``: the networks' conv channels in place of the preset's (None: the preset's).
    """
    epochs = max(1, steps // PAPER_STEPS)
    with tempfile.TemporaryDirectory() as out:
        preset_config = get_preset(preset)
        net = preset_config.net
        if channels is not None:
            net = dataclasses.replace(net, channels=channels)
        config = dataclasses.replace(
            preset_config,
            ppo=dataclasses.replace(preset_config.ppo, precision=precision),
            net=net,
            env_id=env_id,
            reward_mode=reward_mode,
            seed=seed,
            epochs=epochs,
            steps_per_epoch=PAPER_STEPS,
            num_envs=num_envs,
            out_dir=Path(out),
            torch_threads=threads,
            progress=progress,
            tensorboard=False,
        )
        start = time.perf_counter()
        result = train(config, make_env=make_env)
        wall = time.perf_counter() - start
    rows = result.rows
    rollout_s = sum(r["rollout_s"] for r in rows)
    update_s = sum(r["update_s"] for r in rows)
    return {
        "steps": epochs * PAPER_STEPS,
        "wall_s": wall,
        "steps_per_s": epochs * PAPER_STEPS / wall,
        "rollout_s": rollout_s,
        "update_s": update_s,
        "other_s": wall - rollout_s - update_s,
        "rollout_s_per_epoch": statistics.mean(r["rollout_s"] for r in rows),
        "update_s_per_epoch": statistics.mean(r["update_s"] for r in rows),
        "pi_steps_per_epoch": statistics.mean(r["pi_steps"] for r in rows),
        "s_per_gradient_step": sum(r["update_s"] for r in rows)
        / sum(r["pi_steps"] + r["v_steps"] for r in rows),
        "success_rate_last_epoch": rows[-1]["success_rate"],
        "rollout": rollout_mode(config),
    }


def run_sb3(make_env: Any, steps: int, seed: int, threads: int, num_envs: int) -> dict[str, Any]:
    """SB3 PPO with ``CnnPolicy`` and its defaults for ``steps`` env steps (whole rollouts of 2048).

    Timed as ours is: from building the envs and the model to closing the envs.
    """
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import SubprocVecEnv

    class RolloutTimer(BaseCallback):
        """Sums the time SB3 spends collecting rollouts (env steps and the policy's actions)."""

        def __init__(self) -> None:
            super().__init__()
            self.rollout_s = 0.0
            self._start = 0.0

        def _on_rollout_start(self) -> None:
            self._start = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._start

        def _on_step(self) -> bool:
            return True

    torch.set_num_threads(threads)
    start = time.perf_counter()
    env = make_env() if num_envs == 1 else SubprocVecEnv([make_env] * num_envs)
    model = SB3PPO("CnnPolicy", env, seed=seed, device="cpu", verbose=0)
    timer = RolloutTimer()
    model.learn(total_timesteps=steps, callback=timer)
    env.close()
    wall = time.perf_counter() - start
    successes = list(model.ep_success_buffer or ())  # the envs' is_success, last 100 episodes
    return {
        "steps": int(model.num_timesteps),
        "wall_s": wall,
        "steps_per_s": model.num_timesteps / wall,
        "rollout_s": timer.rollout_s,
        "other_s": wall - timer.rollout_s,
        "success_rate_last_100": float(statistics.mean(successes)) if successes else None,
    }


def projected_minutes(ours: dict[str, Any], epochs: int = PAPER_EPOCHS) -> float:
    """The paper's schedule from a run of ours: its mean epoch ``epochs`` times, its setup once [min]."""
    measured_epochs = ours["steps"] // PAPER_STEPS
    per_epoch = (ours["rollout_s"] + ours["update_s"]) / measured_epochs
    return (ours["other_s"] + epochs * per_epoch) / 60


def paired_ratios(rounds: list[tuple[dict[str, Any], dict[str, Any]]]) -> list[float]:
    """Ours' throughput over SB3's, round by round (each pair ran back to back)."""
    return [ours["steps_per_s"] / sb3["steps_per_s"] for ours, sb3 in rounds]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", choices=("auto", "arm", "dummy"), default="auto", help="env to train on")
    parser.add_argument("--steps", type=int, default=8000, help="env steps for each trainer (default 8000)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for both trainers")
    parser.add_argument("--num-envs", type=int, default=1, help="envs stepped in parallel, both trainers")
    parser.add_argument("--repeats", type=int, default=5, help="timed full-batch steps per CNN size")
    parser.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="runs of ours and SB3, alternating which goes first; the ratio is their median (default 1)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--reward-mode",
        choices=sorted(REWARDS),
        default=TrainConfig().reward_mode,
        help="the task's reward for both trainers (default: training's)",
    )
    parser.add_argument(
        "--no-variants",
        action="store_true",
        help="run only ours (paper preset, default precision) and SB3: leave out the float32 and "
        "minibatch runs (for long --steps)",
    )
    parser.add_argument(
        "--channels",
        type=int,
        nargs=3,
        default=None,
        metavar="C",
        help="conv channels of our networks in every run of ours (default: NetworkConfig's, "
        f"{' '.join(map(str, NetworkConfig().channels))}); the full-batch step is also timed at this size",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    sizes = dict(SIZES)
    channels = None if args.channels is None else tuple(args.channels)
    if channels is not None:
        try:
            sizes["ours"] = NetworkConfig(channels=channels)
        except InvalidConfig as error:
            parser.error(f"--channels: {error}")

    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats}: give at least 1 timed step per CNN size")
    if args.rounds < 1:
        parser.error(f"--rounds {args.rounds}: give at least 1 round of both trainers")
    try:  # before anything runs: ours alone may take a quarter of an hour
        import stable_baselines3  # noqa: F401
    except ImportError:
        print(
            "error: stable-baselines3 is not installed; `make bench` installs it (with the other peers)",
            file=sys.stderr,
        )
        return 2
    tune_allocator()
    torch.set_num_threads(args.threads)
    use_arm = args.env == "arm" or (args.env == "auto" and ARM_ENV in gym.registry)
    if args.env == "arm" and ARM_ENV not in gym.registry:
        print(
            f"error: {ARM_ENV} is not registered (stack/policy/env.py missing?); use --env dummy",
            file=sys.stderr,
        )
        return 2
    env_id = ARM_ENV if use_arm else "dummy"

    task = dataclasses.replace(TrainConfig(), env_id=ARM_ENV, reward_mode=args.reward_mode)
    make_env = make_env_factory(task) if use_arm else DummyImageEnv

    log = sys.stderr if args.json else sys.stdout
    step_times = {}
    auto = "bfloat16" if update_dtype("auto") == torch.bfloat16 else "float32"
    # Without native bf16, oneDNN emulates it some 10 times slower, and training updates in float32.
    precisions: tuple[Precision, ...] = ("float32", "bfloat16") if auto == "bfloat16" else ("float32",)
    if auto == "float32":
        print("full-batch steps in bf16: not timed (this CPU has no native bf16)", file=log)
    for name, cfg in sizes.items():
        for precision in precisions:
            key = name if precision == "float32" else f"{name}_bf16"
            step_times[key] = time_full_batch_step(cfg, PAPER_STEPS, args.repeats, precision)
            print(
                f"full-batch step on {PAPER_STEPS} images, {name:6s} {cfg.channels} {precision:8s}: "
                f"{step_times[key]:.3f} s",
                file=log,
            )
    progress = sys.stderr.isatty()  # a bar for ours' epochs where someone watches
    common = (env_id, make_env, args.reward_mode, args.steps, args.seed, args.threads, args.num_envs)
    rounds: list[tuple[dict[str, Any], dict[str, Any]]] = []
    for index in range(args.rounds):
        # Alternate which trainer goes first, so that a change of the machine's load between the
        # two halves of a round does not favour one of them every time.
        first, second = ("ours", "sb3") if index % 2 == 0 else ("sb3", "ours")
        runs: dict[str, dict[str, Any]] = {}
        for name in (first, second):
            if name == "ours":
                runs[name] = run_ours(*common, "paper", progress=progress, channels=channels)
            else:
                runs[name] = run_sb3(make_env, args.steps, args.seed, args.threads, args.num_envs)
            label = f"ours (paper, {auto})" if name == "ours" else "sb3"
            print(f"round {index + 1}, {label}: {runs[name]['steps_per_s']:.1f} steps/s", file=log)
        rounds.append((runs["ours"], runs["sb3"]))
    ratios = paired_ratios(rounds)
    ours, sb3 = rounds[0]
    ours32: dict[str, Any] | None = None
    minibatch: dict[str, Any] | None = None
    if not args.no_variants:
        ours32 = ours
        if auto != "float32":
            ours32 = run_ours(*common, "paper", "float32", progress=progress, channels=channels)
            print(f"ours (paper, float32): {ours32['steps_per_s']:.1f} steps/s", file=log)
        minibatch = run_ours(*common, "minibatch", progress=progress, channels=channels)
        print(f"ours (minibatch): {minibatch['steps_per_s']:.1f} steps/s", file=log)

    # The paper's schedule: 50 epochs as measured, and the worst case where KL never stops early.
    projected_min = projected_minutes(ours)
    step_key = "ours_bf16" if auto == "bfloat16" else "ours"
    worst_min = PAPER_EPOCHS * (ours["rollout_s_per_epoch"] + 160 * step_times[step_key]) / 60
    result = {
        "env": env_id,
        "reward_mode": args.reward_mode if use_arm else None,
        "steps": ours["steps"],
        "threads": args.threads,
        "num_envs": args.num_envs,
        "ours_steps_per_s": statistics.median(o["steps_per_s"] for o, _ in rounds),
        "sb3_steps_per_s": statistics.median(b["steps_per_s"] for _, b in rounds),
        "ratio_ours_over_sb3": statistics.median(ratios),
        "rounds": args.rounds,
        "ratio_per_round": ratios,
        "ours_steps_per_s_per_round": [o["steps_per_s"] for o, _ in rounds],
        "sb3_steps_per_s_per_round": [b["steps_per_s"] for _, b in rounds],
        "ours_rollout_s": ours["rollout_s"],
        "ours_update_and_setup_s": ours["update_s"] + ours["other_s"],
        "sb3_rollout_s": sb3["rollout_s"],
        "sb3_update_and_setup_s": sb3["other_s"],
        "update_precision": auto,
        "ours_channels": list(sizes["ours"].channels),
        "ours_s_per_gradient_step": ours["s_per_gradient_step"],
        "ours_rollout_s_per_epoch": ours["rollout_s_per_epoch"],
        "ours_update_s_per_epoch": ours["update_s_per_epoch"],
        "ours_pi_steps_per_epoch": ours["pi_steps_per_epoch"],
        "ours_rollout": ours["rollout"],
        "sb3_steps": sb3["steps"],
        "ours_success_rate_last_epoch": ours["success_rate_last_epoch"],
        "sb3_success_rate_last_100_episodes": sb3["success_rate_last_100"],
        "full_batch_step_s": step_times,
        "paper_schedule_projected_min": projected_min,
        "paper_schedule_worst_case_min": worst_min,
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
    }
    if ours32 is not None:
        result |= {
            "ours_float32_steps_per_s": ours32["steps_per_s"],
            "ratio_ours_float32_over_sb3": ours32["steps_per_s"] / sb3["steps_per_s"],
            "ours_float32_update_s_per_epoch": ours32["update_s_per_epoch"],
            "ours_float32_pi_steps_per_epoch": ours32["pi_steps_per_epoch"],
            "ours_float32_s_per_gradient_step": ours32["s_per_gradient_step"],
        }
    if minibatch is not None:
        result |= {
            "ours_minibatch_steps_per_s": minibatch["steps_per_s"],
            "ratio_ours_minibatch_over_sb3": minibatch["steps_per_s"] / sb3["steps_per_s"],
        }
    if args.json:
        print(json.dumps(result))
        return 0
    print()
    print(
        f"env: {env_id}, ours {ours['steps']} steps, SB3 {sb3['steps']} steps, {args.num_envs} env(s), "
        f"{args.threads} torch threads, {args.rounds} round(s)"
    )
    print(f"{'trainer (round 1)':34s} {'steps/s':>9s}")
    print(f"{'ours (paper preset, ' + auto + ')':34s} {ours['steps_per_s']:9.1f}")
    if ours32 is not None and ours32 is not ours:
        print(f"{'ours (paper preset, float32)':34s} {ours32['steps_per_s']:9.1f}")
    if minibatch is not None:
        print(f"{'ours (minibatch preset)':34s} {minibatch['steps_per_s']:9.1f}")
    print(f"{'SB3 PPO CnnPolicy (defaults)':34s} {sb3['steps_per_s']:9.1f}")
    per_round = ", ".join(f"{r:.2f}" for r in ratios)
    print(f"ratio ours / SB3: {result['ratio_ours_over_sb3']:.2f} (median of the rounds: {per_round})")
    print(
        f"time stepping the envs / the rest (updates, setup), round 1: ours {ours['rollout_s']:.0f} / "
        f"{ours['update_s'] + ours['other_s']:.0f} s, SB3 {sb3['rollout_s']:.0f} / {sb3['other_s']:.0f} s"
    )
    sb3_success = sb3["success_rate_last_100"]
    print(
        f"training success at the end: ours {ours['success_rate_last_epoch']:.2f} (last epoch), "
        f"SB3 {'-' if sb3_success is None else f'{sb3_success:.2f}'} (last 100 episodes)"
    )
    if ours32 is not None and ours32 is not ours:
        print(
            f"per gradient step in the update: {ours['s_per_gradient_step']:.3f} s ({auto}), "
            f"{ours32['s_per_gradient_step']:.3f} s (float32); policy steps before the KL stop "
            f"{ours['pi_steps_per_epoch']:.0f} and {ours32['pi_steps_per_epoch']:.0f}"
        )
    print(
        f"ours per epoch: rollout {ours['rollout_s_per_epoch']:.1f} s ({ours['rollout']}), "
        f"update {ours['update_s_per_epoch']:.1f} s "
        f"({ours['pi_steps_per_epoch']:.0f} policy steps before the KL stop, 80 value steps)"
    )
    measured = "measured" if ours["steps"] >= PAPER_EPOCHS * PAPER_STEPS else "projected"
    print(
        f"paper schedule (50 x 4000 steps): {projected_min:.1f} min {measured}, "
        f"{worst_min:.1f} min if KL never stops"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
