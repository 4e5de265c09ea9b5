"""Baselines: the scripted reach from pixels succeeds; the random policy's rate is measured and printed."""

import gymnasium as gym
import numpy as np
import pytest

import stack
from stack.policy.baselines import (
    BASELINES,
    RandomPolicy,
    ScriptedPolicy,
    evaluate,
    make_baseline,
    run_episode,
    success_rate,
)
from stack.policy.env import ArmGraspEnv
from stack.policy.exceptions import InvalidConfig


@pytest.fixture(scope="module")
def env():
    environment = gym.make(stack.ENV_ID)
    yield environment
    environment.close()


def test_scripted_from_pixels_succeeds_on_95_percent_of_50_seeded_episodes(env):
    results = evaluate(env, ScriptedPolicy(env), range(50))
    rate = success_rate(results)
    steps = [r.steps for r in results]
    returns = [r.episode_return for r in results]
    print(
        f"scripted from pixels: {rate:.0%} of 50 succeed; steps {np.mean(steps):.1f} mean, {max(steps)} max; "
        f"return {np.mean(returns):.2f} mean (hierarchical)"
    )
    assert rate >= 0.95, [(r.seed, r.outcome, round(r.final_dis, 4)) for r in results if not r.success]
    assert all(r.outcome == "reached" for r in results if r.success)


def test_random_policy_success_is_measured_and_printed(env):
    random_results = evaluate(env, RandomPolicy(seed=0), range(30))
    scripted_results = evaluate(env, ScriptedPolicy(env), range(30, 40))
    rate = success_rate(random_results)
    returns = np.array([r.episode_return for r in random_results])
    nearest = np.array([r.final_dis for r in random_results])
    print(
        f"random policy: {rate:.0%} of 30 succeed; return {returns.mean():.2f} mean "
        f"[{returns.min():.2f}, {returns.max():.2f}]; final dis {np.median(nearest):.3f} m median"
    )
    assert all(r.steps <= 50 for r in random_results)
    assert all((r.outcome == "step_limit") == (r.steps == 50) for r in random_results)
    # The scale the random rate is read against: the scripted baseline grasps on these seeds.
    assert success_rate(scripted_results) >= 0.9 > rate


def test_scripted_policy_sees_the_target_only_in_pixels(env):
    blind = gym.make(stack.ENV_ID)
    policy = ScriptedPolicy(blind)
    unwrapped = blind.unwrapped
    assert isinstance(unwrapped, ArmGraspEnv)
    obs, info = blind.reset(seed=8)
    # Paint the cube the table's colour: the simulator still knows where it is, the camera does not.
    body = unwrapped.sim.world.object.getBodyNode(0)
    body.getShapeNode(0).getVisualAspect().setRGBA(np.array([0.5, 0.35, 0.2, 1.0]))
    unwrapped.sim.renderer.refresh_colors()
    for _ in range(10):
        action = policy(obs, info)
        np.testing.assert_array_equal(action, np.zeros(3, np.float32))
        obs, _, _, _, info = blind.step(action)
    assert policy.target is None and policy.misses == 10
    blind.close()

    policy = ScriptedPolicy(env)
    result = run_episode(env, policy, seed=8)
    truth = env.unwrapped.sim.object_pose()[:3, 3]
    assert result.success and policy.target is not None
    assert np.linalg.norm((policy.target.position_world - truth)[:2]) < 0.005  # estimated from pixels
    assert truth[2] - policy.target.position_world[2] > 0.05  # and lifted since


def test_scripted_policy_descends_onto_the_target_from_above(env):
    policy = ScriptedPolicy(env)
    obs, info = env.reset(seed=12)
    heights, horizontal = [], []
    for _ in range(50):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        tcp = info["tcp_position"]
        assert policy.target is not None
        heights.append(tcp[2])
        horizontal.append(np.linalg.norm((tcp - policy.target.position_world)[:2]))
        if terminated or truncated:
            break
    assert policy.target is not None
    low = [h for h, d in zip(heights, horizontal, strict=True) if d > 0.02]
    assert min(low) > policy.target.position_world[2] + 0.03, "far from the target the fingers stay high"
    assert info["outcome"] == "reached"


def test_random_policy_is_seeded_and_in_range():
    a, b = RandomPolicy(3), RandomPolicy(3)
    obs = np.zeros((4, 84, 84), np.uint8)
    actions = np.array([a(obs, {}) for _ in range(100)])
    np.testing.assert_array_equal(actions, [b(obs, {}) for _ in range(100)])
    assert actions.shape == (100, 3) and actions.dtype == np.float32
    assert actions.min() >= -1.0 and actions.max() <= 1.0 and actions.std() > 0.4


def test_baseline_registry(env):
    assert sorted(BASELINES) == ["random", "scripted"]
    assert isinstance(make_baseline("scripted", env), ScriptedPolicy)
    assert isinstance(make_baseline("random", env, seed=1), RandomPolicy)
    with pytest.raises(InvalidConfig, match="random"):
        make_baseline("greedy", env)
    with pytest.raises(InvalidConfig, match="ArmGraspEnv"):
        ScriptedPolicy(gym.make("CartPole-v1"))
    assert isinstance(env.unwrapped, ArmGraspEnv)
