"""The shipped policy on the real task: it loads and grasps on held-out episodes.

Fails until a trained policy is shipped with ``python -m stack.policy.experiment --ship``.
"""

from stack.policy.checkpoint import load_checkpoint
from stack.policy.evaluate import SHIPPED_CHECKPOINT, EvalConfig, evaluate
from stack.policy.experiment import MAX_SHIPPED_BYTES

TEST_SEED = 2
"""Held-out episodes apart from those the experiment chose (seed 0) and confirmed (seed 1) the policy on."""


def test_shipped_checkpoint_is_small_and_was_trained_on_the_task():
    assert SHIPPED_CHECKPOINT.is_file(), f"no shipped policy at {SHIPPED_CHECKPOINT}"
    assert SHIPPED_CHECKPOINT.stat().st_size < MAX_SHIPPED_BYTES
    config = load_checkpoint(SHIPPED_CHECKPOINT)["config"]
    assert config["env_id"] == "stack/ArmGrasp-v0"


def test_shipped_policy_grasps_on_at_least_45_of_50_held_out_seeds():
    report = evaluate(EvalConfig(trials=(50,), seed=TEST_SEED, out=None, figures=False, progress=False))
    summary = report.summary("policy", 50)
    failed = [e.seed for e in report.rows["policy"] if not e.success]
    assert summary.successes >= 45, f"{summary.successes}/50 grasps; failed episodes: {failed}"
