import gymnasium as gym
import numpy as np
import point_env  # noqa: F401 (registers the point env)

from stack.policy.checkpoint import load_policy
from stack.policy.config import TrainConfig
from stack.policy.train import train

EPISODES = 20


def _success_rate(act, seed: int) -> float:
    env = gym.make("PointTargetFixed-v0", reward_mode="dense")
    successes = 0
    for episode in range(EPISODES):
        obs, _ = env.reset(seed=seed + episode)
        done, info = False, dict[str, object]()
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        successes += bool(info["is_success"])
    return successes / EPISODES


def test_the_paper_preset_learns_to_move_the_point_to_the_target_from_pixels(tmp_path):
    # The paper's update (80 + 80 full-batch steps, early stop on KL) on a small batch.
    config = TrainConfig(
        env_id="point_env:PointTargetFixed-v0",
        reward_mode="dense",
        epochs=8,
        steps_per_epoch=500,
        out_dir=tmp_path,
        progress=False,
        tensorboard=False,
    )
    result = train(config)
    first, last = result.rows[0], result.rows[-1]
    assert last["return_mean"] > first["return_mean"] + 3.0
    assert last["success_rate"] >= 0.8 > first["success_rate"]

    rng = np.random.default_rng(0)
    random_rate = _success_rate(lambda obs: rng.uniform(-1, 1, size=3), seed=1000)
    trained_rate = _success_rate(load_policy(tmp_path / "checkpoint.pt"), seed=1000)
    print(f"held-out success: trained {trained_rate:.2f}, random {random_rate:.2f}")
    assert trained_rate >= 0.9
    assert trained_rate > random_rate + 0.4
