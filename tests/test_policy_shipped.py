"""The shipped policy: small, trained on the task, reproducible, and it grasps.

``python -m stack.policy.evaluate`` measures the same on other held-out episodes and the
README's comparison reports it.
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


def test_shipped_policy_runs_the_held_out_test_reproducibly():
    config = EvalConfig(trials=(5,), seed=TEST_SEED, out=None, figures=False, progress=False)
    first = evaluate(config).rows["policy"]
    again = evaluate(config).rows["policy"]
    assert len(first) == 5
    assert [(e.seed, e.steps, e.success) for e in first] == [(e.seed, e.steps, e.success) for e in again]
    assert all(1 <= e.steps <= 50 for e in first)


def test_shipped_policy_grasps_at_least_45_of_50_held_out_episodes():
    config = EvalConfig(trials=(50,), seed=TEST_SEED, out=None, figures=False, progress=False)
    summary = evaluate(config).summary("policy", 50)
    print(f"shipped policy: {summary.successes}/50 grasps on held-out seed {TEST_SEED}")
    assert summary.successes >= 45
