"""Rollouts, per env against lockstep (``TrainConfig.rollout``), same run.

One epoch's rollout (``--steps`` env steps over ``--num-envs`` envs, the trainer's own code) of
two policies: the untrained one of seed 0, whose episodes rarely end in a grasp (an early epoch),
and the shipped one, which grasps in most episodes (a late epoch: the grasp, some 50 control
periods, is simulated inside the reaching step). Each round runs every (policy, mode) pair once,
the modes in alternating order, so that changing machine load hits them alike; medians over
rounds, and the paired ratio (the median over rounds of lockstep's time over per env's). Both
modes must give the same numbers; the bench checks that they did.

    python bench/rollout.py            # table
    python bench/rollout.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

# Runnable as `python bench/rollout.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stack.policy.config import PPOConfig, TrainConfig
from stack.policy.evaluate import SHIPPED_CHECKPOINT
from stack.policy.train import TIME_FIELDS, train

MODES = ("per_env", "lockstep")
POLICIES = ("untrained", "shipped")


def rollout_s(policy: str, mode: str, steps: int, num_envs: int, seed: int) -> tuple[float, dict[str, Any]]:
    """Seconds of one epoch's rollout, and the epoch's log row without its times."""
    with tempfile.TemporaryDirectory() as out:
        config = TrainConfig(
            epochs=1,
            steps_per_epoch=steps,
            num_envs=num_envs,
            seed=seed,
            rollout=mode,  # type: ignore[arg-type]
            init_from=SHIPPED_CHECKPOINT if policy == "shipped" else None,
            out_dir=Path(out),
            progress=False,
            tensorboard=False,
            ppo=PPOConfig(train_pi_iters=1, train_v_iters=1),  # the update is not timed
        )
        row = train(config).rows[0]
    return row["rollout_s"], {key: value for key, value in row.items() if key not in TIME_FIELDS}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="rounds of every (policy, mode) pair")
    parser.add_argument("--steps", type=int, default=4000, help="env steps of the epoch (default 4000)")
    parser.add_argument("--num-envs", type=int, default=2, help="envs (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()

    log = sys.stderr if args.json else sys.stdout
    times: dict[tuple[str, str], list[float]] = {(p, m): [] for p in POLICIES for m in MODES}
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    same = True
    for round_ in range(args.rounds):
        for policy in POLICIES:
            for mode in MODES if round_ % 2 == 0 else MODES[::-1]:
                seconds, row = rollout_s(policy, mode, args.steps, args.num_envs, args.seed)
                times[policy, mode].append(seconds)
                same &= rows.setdefault((policy, "any"), row) == row
                rows[policy, mode] = row
                print(
                    f"round {round_ + 1}, {policy:9s} {mode:8s}: {seconds:6.2f} s "
                    f"({row['episodes']} episodes, grasp rate {row['success_rate']:.2f})",
                    file=log,
                    flush=True,
                )
    result: dict[str, Any] = {
        "steps": args.steps,
        "num_envs": args.num_envs,
        "rounds": args.rounds,
        "same_numbers": same,
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
    }
    for policy in POLICIES:
        per_env, lockstep = times[policy, "per_env"], times[policy, "lockstep"]
        row = rows[policy, "per_env"]
        result[policy] = {
            "per_env_s_median": statistics.median(per_env),
            "lockstep_s_median": statistics.median(lockstep),
            "lockstep_over_per_env": statistics.median(lockstep) / statistics.median(per_env),
            "lockstep_over_per_env_paired": statistics.median(
                b / a for a, b in zip(per_env, lockstep, strict=True)
            ),
            "per_env_s": per_env,
            "lockstep_s": lockstep,
            "episodes": row["episodes"],
            # No episode ended: no rate (null, not NaN, which strict JSON has not).
            "grasp_rate": row["success_rate"] if row["episodes"] else None,
        }
    if args.json:
        print(json.dumps(result))
        return 0 if same else 1
    print()
    print(f"one epoch's rollout, {args.steps} steps over {args.num_envs} envs, {args.rounds} rounds")
    header = f"{'policy':10s} {'per env':>9s} {'lockstep':>9s} {'ratio':>6s} {'paired':>7s}"
    print(f"{header}  episodes, grasp rate")
    for policy in POLICIES:
        r = result[policy]
        print(
            f"{policy:10s} {r['per_env_s_median']:8.2f}s {r['lockstep_s_median']:8.2f}s "
            f"{r['lockstep_over_per_env']:6.2f} {r['lockstep_over_per_env_paired']:7.2f}  "
            f"{r['episodes']}, {r['grasp_rate']:.2f}"
        )
    print(f"same numbers in both modes: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
