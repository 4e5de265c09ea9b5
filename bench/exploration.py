"""What an untrained policy finds: the tiers a random policy enters from home and from a near start.

A run takes off once its episodes enter the 5 cm tier (``docs/results``), so this measures how
often the policy's own starting noise gets there: every step samples the untrained actor's
Gaussian (mean 0, ``NetworkConfig.log_std_init``), clipped to the action box, on the same
held-out episodes from each start (``stack/ArmGrasp-v0``, the tiers paid once): from home (the
paper) and from the start-state curriculum's near start (``start_near_probability`` 1).
``--log-std`` compares other initial spreads on the same episodes (SB3's PPO starts at 0).

    python bench/exploration.py                     # table
    python bench/exploration.py --log-std -0.5 0    # ours and SB3's initial spread
    python bench/exploration.py --json              # one JSON object
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

# Runnable as `python bench/exploration.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from stack.policy.config import NetworkConfig
from stack.policy.env import ArmGraspEnv, EnvConfig
from stack.policy.rewards import TIERS

STARTS = {"home": 0.0, "near": 1.0}
"""Start name -> ``start_near_probability``."""
FIRST_EPISODE_SEED = 20_000_000
"""Episode seeds of this measurement, apart from the training and test seeds."""


def explore(env: ArmGraspEnv, near: float, episodes: int, seed: int, log_std: float) -> dict[str, Any]:
    """Shares of ``episodes`` random episodes that enter each tier, and that grasp."""
    std = math.exp(log_std)
    rng = np.random.default_rng(seed)
    closest, grasped, starts = [], 0, []
    for episode in range(episodes):
        _, info = env.reset(seed=FIRST_EPISODE_SEED + episode, options={"start_near_probability": near})
        starts.append(info["dis"])
        best, done = info["dis"], False
        while not done:
            action = np.clip(rng.normal(0.0, std, 3), -1.0, 1.0).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            best = min(best, info["dis"])
            done = terminated or truncated
        closest.append(best)
        grasped += bool(info.get("is_success", False))
    nearest = np.asarray(closest)
    result: dict[str, Any] = {
        "start_dis_median_m": float(np.median(starts)),
        "closest_dis_median_m": float(np.median(nearest)),
        "grasped": grasped / episodes,
    }
    for bound, _ in TIERS:
        result[f"within_{round(bound * 100)}cm"] = float(np.mean(nearest <= bound))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per start")
    parser.add_argument("--seed", type=int, default=0, help="seed of the action noise")
    parser.add_argument(
        "--log-std",
        type=float,
        nargs="+",
        default=[NetworkConfig().log_std_init],
        help="initial log standard deviations of the actions to compare (default: the network's, "
        f"{NetworkConfig().log_std_init})",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()
    if not all(math.isfinite(v) for v in args.log_std):
        parser.error(f"--log-std {args.log_std}: give finite numbers")
    env = ArmGraspEnv(EnvConfig(reward_mode="hierarchical_once"))
    by_log_std: dict[str, dict[str, Any]] = {}
    try:
        for log_std in args.log_std:
            rows = by_log_std.setdefault(str(log_std), {})
            for name, near in STARTS.items():
                start = time.perf_counter()
                rows[name] = explore(env, near, args.episodes, args.seed, log_std)
                rows[name]["seconds"] = time.perf_counter() - start
    finally:
        env.close()
    first = str(args.log_std[0])
    # The first spread's rows at the top level, as with one spread; every spread under by_log_std.
    result: dict[str, Any] = {"episodes": args.episodes, "log_std": args.log_std[0], **by_log_std[first]}
    result["by_log_std"] = by_log_std
    if args.json:
        print(json.dumps(result))
        return
    tiers = [f"within_{round(bound * 100)}cm" for bound, _ in reversed(TIERS)]
    header = " ".join(f"{t:>12s}" for t in tiers)
    print(f"{'log std':>7s} {'start':6s} {'start dis':>10s} {'closest':>8s} {header}  grasped")
    for log_std, rows in by_log_std.items():
        for name in STARTS:
            row = rows[name]
            shares = " ".join(f"{row[t]:12.2f}" for t in tiers)
            print(
                f"{float(log_std):7.2f} {name:6s} {row['start_dis_median_m']:9.3f}m "
                f"{row['closest_dis_median_m']:7.3f}m {shares}  {row['grasped']:7.2f}"
            )


if __name__ == "__main__":
    main()
