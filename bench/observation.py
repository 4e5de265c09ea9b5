"""Which camera shows the policy what it needs: regress the TCP-to-target vector from observations.

For each camera of ``stack/ArmGrasp-v0`` (``wrist`` and ``scene``), episodes are run under a noisy
approach (each step moves at a random speed towards the target, plus Gaussian noise, so the frames
cover far and near), and every observation is paired with the true vector from the TCP to the
target's centre. The policy's own CNN trunk (``NetworkConfig``'s default) with a linear head is
then fitted to these pairs by Adam for the same wall-clock time per camera, and tested on held-out
episodes. A camera whose frames let this network place the target to within the task's 1 cm is
one a policy can learn to reach from; one whose error stays at several cm is not.

    python bench/observation.py            # table
    python bench/observation.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

# Runnable as `python bench/observation.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import torch
from torch import nn

from stack.policy.config import NetworkConfig
from stack.policy.env import ArmGraspEnv, EnvConfig
from stack.policy.networks import CNNTrunk, preprocess

SCALE = 0.1
"""Targets are fitted in units of 10 cm, so that the outputs are of order one."""


def collect(camera: str, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations (n, 4, 84, 84) uint8 and TCP-to-target vectors (n, 3) [m] of ``episodes`` episodes."""
    env = ArmGraspEnv(EnvConfig(camera=camera))
    rng = np.random.default_rng(seed)
    frames, vectors = [], []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        speed, noise = rng.uniform(0.2, 1.2), rng.uniform(0.1, 0.8)
        done = False
        while not done:
            vector = env.sim.object_pose()[:3, 3] - info["tcp_position"]
            frames.append(obs)
            vectors.append(vector)
            action = np.clip(vector / env.config.max_step_m * speed + rng.normal(0.0, noise, 3), -1, 1)
            obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
            done = terminated or truncated
    env.close()
    return np.stack(frames), np.asarray(vectors, np.float32)


def fit(
    train: tuple[np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray],
    seconds: float,
    seed: int,
    gradient_steps: int | None = None,
) -> dict[str, Any]:
    """Fit the trunk + linear head for ``gradient_steps`` Adam steps, else ``seconds``; test errors [cm].

    A step count makes the fit a function of the seed alone; a time budget depends on the machine's load.
    """
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)  # the linear head's default initialisation draws from torch's global generator
    cfg = NetworkConfig()
    model = nn.Sequential(CNNTrunk((4, 84, 84), cfg, generator), nn.Linear(cfg.hidden, 3))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    x_train, y_train = torch.from_numpy(train[0]), torch.from_numpy(train[1]) / SCALE
    steps, start = 0, time.perf_counter()
    while steps < gradient_steps if gradient_steps is not None else time.perf_counter() - start < seconds:
        idx = torch.randint(0, len(x_train), (128,), generator=generator)
        loss = (model(preprocess(x_train[idx])) - y_train[idx]).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        steps += 1
    with torch.no_grad():
        x_test = torch.from_numpy(test[0])
        predicted = torch.cat([model(preprocess(x_test[i : i + 500])) for i in range(0, len(x_test), 500)])
    error = (predicted.numpy() * SCALE - test[1]) * 100.0
    norm = np.linalg.norm(error, axis=1)
    near = np.linalg.norm(test[1], axis=1) < 0.05
    guess = np.linalg.norm(test[1] - train[1].mean(axis=0), axis=1) * 100.0
    return {
        "gradient_steps": steps,
        "median_error_cm": float(np.median(norm)),
        "median_error_near_cm": float(np.median(norm[near])) if near.any() else None,
        "near_samples": int(near.sum()),
        "within_1cm": float(np.mean(norm < 1.0)),
        "rmse_per_axis_cm": [float(v) for v in np.sqrt((error**2).mean(axis=0))],
        "mean_guess_median_error_cm": float(np.median(guess)),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table or one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--cameras", nargs="+", default=["wrist", "scene"], help="cameras to compare")
    parser.add_argument("--episodes", type=int, default=300, help="training episodes per camera")
    parser.add_argument("--test-episodes", type=int, default=60, help="held-out episodes per camera")
    parser.add_argument("--seconds", type=float, default=120.0, help="fitting time per camera [s]")
    parser.add_argument(
        "--gradient-steps",
        type=int,
        help="fit for this many Adam steps per camera instead of --seconds (repeatable: the seed decides)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes, the noise and the fit")
    args = parser.parse_args(argv)
    if args.gradient_steps is not None and args.gradient_steps < 1:
        parser.error(f"--gradient-steps {args.gradient_steps}: give at least 1")
    torch.set_num_threads(args.threads)
    results: dict[str, Any] = {}
    for camera in args.cameras:
        train = collect(camera, args.episodes, args.seed)
        test = collect(camera, args.test_episodes, args.seed + 1_000_000)
        results[camera] = {
            "train_samples": len(train[0]),
            **fit(train, test, args.seconds, args.seed, args.gradient_steps),
        }
    if args.json:
        print(json.dumps({"seconds": args.seconds, "cameras": results}))
        return 0
    print(f"TCP-to-target regression, {args.seconds:.0f} s of Adam per camera, test on held-out episodes")
    print(f"{'camera':8} {'samples':>8} {'steps':>6} {'median':>8} {'near<5cm':>9} {'<1cm':>6} {'guess':>7}")
    for camera, r in results.items():
        near = "-" if r["median_error_near_cm"] is None else f"{r['median_error_near_cm']:.2f}"
        print(
            f"{camera:8} {r['train_samples']:8d} {r['gradient_steps']:6d} {r['median_error_cm']:6.2f}cm"
            f" {near:>7}cm {r['within_1cm']:6.2f} {r['mean_guess_median_error_cm']:5.1f}cm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
