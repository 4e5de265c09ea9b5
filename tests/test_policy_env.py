"""The task environment: spaces and checker, determinism, bad actions, observation content, vector envs."""

import dataclasses
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import stack
from stack.policy.env import (
    ArmGraspEnv,
    EnvConfig,
    EpisodeError,
    InvalidAction,
    check_action,
)
from stack.policy.exceptions import InvalidConfig, PolicyError
from stack.policy.vector import KeepInfo, make_vector_env
from stack.sim_dart.config import RandomizationConfig


@pytest.fixture(scope="module")
def env():
    environment = ArmGraspEnv()
    yield environment
    environment.close()


def play(env, seed, actions):
    """Observations, rewards, flags and infos of the episode from ``seed`` under ``actions``, to its end."""
    obs, info = env.reset(seed=seed)
    trace = [(obs, 0.0, False, False, info)]
    for action in actions:
        trace.append(env.step(action))
        if trace[-1][2] or trace[-1][3]:
            break
    return trace


def test_registered_on_import_without_torch_or_dart():
    code = (
        "import sys, gymnasium, stack; spec = gymnasium.spec('stack/ArmGrasp-v0'); "
        "assert spec.entry_point == 'stack.policy.env:ArmGraspEnv', spec; "
        "heavy = [m for m in ('torch', 'dartpy', 'stack.policy.env') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert stack.ENV_ID == "stack/ArmGrasp-v0"


def test_gymnasium_env_checker_passes():
    made = gym.make(stack.ENV_ID, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(made.unwrapped)
    assert [str(w.message) for w in caught] == []
    made.reset(seed=0)
    frame = made.render()
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    made.close()


def test_spaces_and_info(env):
    assert env.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    assert set(info) == {"dis", "is_success", "steps", "outcome", "tcp_position"}
    assert info["steps"] == 0 and info["outcome"] == "running" and not info["is_success"]
    home = np.asarray(env.config.sim.home_tcp)
    np.testing.assert_allclose(info["tcp_position"], home, atol=1e-3)
    assert info["dis"] == pytest.approx(np.linalg.norm(home - env.sim.object_pose()[:3, 3]))
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["steps"] == 1


def test_same_seed_same_episode_step_for_step():
    actions = np.random.default_rng(5).uniform(-1, 1, (30, 3)).astype(np.float32)
    first, second = ArmGraspEnv(), ArmGraspEnv()
    play(second, 11, actions[::-1])  # a different episode first must not leak into the next one
    a, b = play(first, 3, actions), play(second, 3, actions)
    assert len(a) == len(b) == 31
    for (obs_a, r_a, term_a, trunc_a, info_a), (obs_b, r_b, term_b, trunc_b, info_b) in zip(
        a, b, strict=True
    ):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (r_a, term_a, trunc_a) == (r_b, term_b, trunc_b)
        np.testing.assert_array_equal(info_a["tcp_position"], info_b["tcp_position"])
        assert info_a["dis"] == info_b["dis"]
    other = play(first, 4, actions[:1])
    assert not np.array_equal(other[0][0], a[0][0]), "another seed must place the object elsewhere"
    first.close()
    second.close()


@pytest.mark.parametrize(
    ("action", "words"),
    [
        ([np.nan, 0.0, 0.0], "NaN"),
        ([0.0, np.inf, 0.0], "infinity"),
        ([0.0, 0.0, -np.inf], "infinity"),
        ([0.0, 0.0], "shape (3,)"),
        ([[0.0, 0.0, 0.0]], "shape (3,)"),
        (np.zeros((2, 3)), "shape (3,)"),
        ("up", "3 numbers"),
        (None, "shape (3,)"),
    ],
)
def test_bad_actions_are_refused_and_lose_nothing(env, action, words):
    env.reset(seed=1)
    before = env.sim.read_state().positions.copy()
    with pytest.raises(InvalidAction, match=words.replace("(", r"\(").replace(")", r"\)")) as raised:
        env.step(action)
    assert isinstance(raised.value, ValueError)
    np.testing.assert_array_equal(env.sim.read_state().positions, before)
    _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["steps"] == 1


def test_out_of_range_actions_are_clipped():
    np.testing.assert_array_equal(check_action([5.0, -7.0, 0.5]), [1.0, -1.0, 0.5])
    clipped, wild = ArmGraspEnv(), ArmGraspEnv()
    a = play(clipped, 2, [np.array([1.0, -1.0, 0.5], np.float32)] * 3)
    b = play(wild, 2, [np.array([40.0, -3.0, 0.5], np.float32)] * 3)
    for step_a, step_b in zip(a, b, strict=True):
        np.testing.assert_array_equal(step_a[0], step_b[0])
        assert step_a[1] == step_b[1]
    clipped.close()
    wild.close()


def test_step_outside_an_episode_is_refused():
    fresh = ArmGraspEnv(EnvConfig(max_steps=2))
    with pytest.raises(EpisodeError, match="before reset"):
        fresh.step(np.zeros(3, np.float32))
    fresh.reset(seed=0)
    fresh.step(np.zeros(3, np.float32))
    *_, truncated, _ = fresh.step(np.zeros(3, np.float32))
    assert truncated
    with pytest.raises(EpisodeError, match="after the episode ended"):
        fresh.step(np.zeros(3, np.float32))
    fresh.close()


def test_unknown_modes_are_refused():
    with pytest.raises(PolicyError, match="hierarchical_once"):
        ArmGraspEnv(reward_mode="tiered")
    with pytest.raises(PolicyError, match="gray4"):
        ArmGraspEnv(obs_mode="rgb")
    with pytest.raises(PolicyError, match="rgb_array"):
        ArmGraspEnv(render_mode="human")


def test_action_moves_the_tcp_along_the_action(env):
    _, info = env.reset(seed=6)
    start = info["tcp_position"]
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
    moved = info["tcp_position"] - start
    assert moved[0] > 0.05, moved  # about 45 % of 5 x 4 cm set-point steps
    assert abs(moved[1]) < 0.005 and abs(moved[2]) < 0.005, moved


def test_the_wrist_observation_shows_the_cube_at_its_depth(env):
    assert env.config.camera == "wrist"
    for seed in (4, 5, 6):
        obs, _ = env.reset(seed=seed)
        camera = env.sim.camera("wrist")
        top = env.sim.object_pose()[:3, 3] + (0.0, 0.0, 0.02)  # the 4 cm cube's top face
        uv, z = camera.project_with_depth(top)
        u, v = np.round(uv[0]).astype(int)
        assert 0 <= u < 84 and 0 <= v < 84, "the target is in view from home"
        r, g, b = obs[:3, v, u].astype(int)
        assert r > 150 and g < 80 and b < 80, (r, g, b)
        near, far = env.config.observation_perception.depth_range
        seen = near + obs[3, v, u] / 255.0 * (far - near)
        assert abs(seen - z[0]) < 0.01, (seen, z[0])


def test_camera_defaults_are_the_observations_camera(env):
    env.reset(seed=4)
    assert env.sim.camera_name == env.config.camera == "wrist"
    np.testing.assert_array_equal(
        env.sim.camera().world_from_camera, env.sim.camera("wrist").world_from_camera
    )
    assert not np.array_equal(env.sim.camera().world_from_camera, env.sim.camera("scene").world_from_camera)
    np.testing.assert_array_equal(env.render_camera().rgb, env.render_camera("wrist").rgb)


def test_the_scene_camera_observation_shows_the_cube_and_the_gripper():
    env = ArmGraspEnv(EnvConfig(camera="scene"))
    obs, _ = env.reset(seed=4)
    camera = env.sim.camera("scene")
    ((u, v),) = np.round(camera.project(env.sim.object_pose()[:3, 3])).astype(int)
    r, g, b = obs[:3, v, u].astype(int)
    assert r > 150 and g < 80 and b < 80, (r, g, b)
    flange = env.sim.world.flange_pose()[:3, 3]
    uv, z = camera.project_with_depth(flange)
    u, v = np.round(uv[0]).astype(int)
    near, far = env.config.observation_perception.depth_range
    seen = near + obs[3, v, u] / 255.0 * (far - near)
    assert abs(seen - z[0]) < 0.1, (seen, z[0])  # the gripper, not the table behind it
    env.close()


def test_gray4_stacks_the_last_four_frames():
    gray = gym.make(stack.ENV_ID, obs_mode="gray4")
    obs, _ = gray.reset(seed=0)
    assert obs.shape == (4, 84, 84)
    assert all(np.array_equal(obs[0], obs[k]) for k in range(4))
    new, *_ = gray.step(np.array([0.0, 1.0, 0.0], np.float32))
    np.testing.assert_array_equal(new[:3], obs[1:])
    assert not np.array_equal(new[3], obs[3])
    gray.close()


def make_sparse():
    return gym.make(stack.ENV_ID, reward_mode="sparse")


def test_async_vector_env_with_two_processes():
    # forkserver: children start clean whatever this test process has imported.
    envs = gym.vector.AsyncVectorEnv(
        [make_sparse] * 2, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, context="forkserver"
    )
    obs, infos = envs.reset(seed=[21, 22])
    assert obs.shape == (2, 4, 84, 84) and obs.dtype == np.uint8
    single = ArmGraspEnv(reward_mode="sparse")
    expected = play(single, 21, [np.zeros(3, np.float32)] * 3)
    np.testing.assert_array_equal(obs[0], expected[0][0])
    assert not np.array_equal(obs[0], obs[1])
    ended = np.zeros(2, dtype=bool)
    for step in range(55):  # longer than max_steps: each env ends and resets at least once
        action = np.zeros((2, 3), np.float32)
        obs, rewards, terminated, truncated, infos = envs.step(action)
        if step < 3:
            np.testing.assert_array_equal(obs[0], expected[step + 1][0])
        ended |= terminated | truncated
        if np.any(truncated):
            assert np.all(rewards[truncated] == -0.5)
            assert "final_info" in infos
    assert ended.all()
    envs.close()
    single.close()


def test_make_vector_env_steps_as_the_single_env_with_only_the_named_info():
    envs = make_vector_env(make_sparse, 2, info_keys=("is_success",), context="forkserver")
    obs, infos = envs.reset(seed=[21, 22])
    single = ArmGraspEnv(reward_mode="sparse")
    actions = [np.array([0.5, -0.3, 0.2], np.float32)] * 3
    expected = play(single, 21, actions)
    np.testing.assert_array_equal(obs[0], expected[0][0])
    assert set(infos) == {"is_success", "_is_success"}
    for step, action in enumerate(actions, start=1):
        obs, rewards, terminated, truncated, infos = envs.step(np.stack([action, -action]))
        assert truncated[0] == expected[step][3]
        np.testing.assert_array_equal(obs[0], expected[step][0])
        assert rewards[0] == expected[step][1] and terminated[0] == expected[step][2]
        assert set(infos) == {"is_success", "_is_success"}
    envs.close()
    single.close()


def test_keep_info_passes_on_the_named_entries_the_env_gives():
    kept = KeepInfo(ArmGraspEnv(), ("is_success", "speed"))
    _, info = kept.reset(seed=0)
    assert set(info) == {"is_success"}
    _, _, _, _, info = kept.step(np.zeros(3, np.float32))
    assert set(info) == {"is_success"}
    kept.close()


@pytest.mark.parametrize("num_envs", [0, -1, 1.5])
def test_make_vector_env_refuses_a_bad_number_of_envs(num_envs):
    with pytest.raises(InvalidConfig, match="num_envs"):
        make_vector_env(make_sparse, num_envs)


FORKED_VECTOR_ENV = """
import numpy as np, gymnasium as gym, stack
from stack.policy.env import ArmGraspEnv
parent = ArmGraspEnv()
parent.reset(seed=0)  # this process renders before it forks
envs = gym.vector.AsyncVectorEnv([lambda: gym.make(stack.ENV_ID)] * 2, context="fork")
obs, _ = envs.reset(seed=[1, 2])
for _ in range(3):
    obs, *_ = envs.step(np.zeros((2, 3), np.float32))
assert obs.shape == (2, 4, 84, 84)
envs.close()
print("forked ok")
"""


def test_vector_env_forked_from_a_process_that_has_rendered():
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    done = subprocess.run(
        [sys.executable, "-c", FORKED_VECTOR_ENV], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and "forked ok" in done.stdout, done.stderr[-2000:]


def test_watching_an_episode_does_not_change_its_image_noise():
    """render() draws noise from a stream of its own; the frames a baseline sees stay the seed's."""
    sim = dataclasses.replace(EnvConfig().sim, randomization=RandomizationConfig(noise=True))
    env = ArmGraspEnv(EnvConfig(sim=sim), render_mode="rgb_array")
    try:
        frames = []
        for watched in (False, True):
            env.reset(seed=5)
            if watched:
                env.render()
            frames.append(env.render_camera())
        np.testing.assert_array_equal(frames[0].rgb, frames[1].rgb)
        np.testing.assert_array_equal(frames[0].depth, frames[1].depth)
    finally:
        env.close()
