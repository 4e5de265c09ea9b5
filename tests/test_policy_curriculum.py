"""The start-state curriculum: near starts in the task env and the simulator, and its schedule in training."""

import dataclasses
import math

import numpy as np
import pytest
from test_train import ENV, _comparable, _config

from stack.policy.config import TrainConfig
from stack.policy.env import START_NEAR_DISTANCE, ArmGraspEnv, EnvConfig, _start_offset
from stack.policy.exceptions import InvalidConfig
from stack.policy.train import start_near_probability, train
from stack.robot.scene import WORKSPACE
from stack.sim_dart.driver import START_INSET, SimDriver

NEAR = {"start_near_probability": 1.0}
HOME = {"start_near_probability": 0.0}


@pytest.fixture(scope="module")
def env():
    environment = ArmGraspEnv()
    yield environment
    environment.close()


def _start(env, seed, options=None):
    """(observation, TCP position, object position) at the start of the episode from ``seed``."""
    obs, info = env.reset(seed=seed, options=options)
    return obs, np.asarray(info["tcp_position"]), env.sim.object_pose()[:3, 3].copy()


def test_near_starts_put_the_gripper_above_the_object_outside_the_5_cm_tier(env):
    low, high = START_NEAR_DISTANCE
    distances = []
    for seed in range(8):
        _, tcp, cube = _start(env, seed, NEAR)
        offset = tcp - cube
        distances.append(np.linalg.norm(offset))
        assert offset[2] >= np.linalg.norm(offset[:2]) - 2e-3, "a near start lies above the object"
        np.testing.assert_allclose(env.sim.tcp_pose()[:3, 2], [0, 0, -1], atol=1e-3)  # gripper down
    assert all(low - 2e-3 <= d <= high + 2e-3 for d in distances), distances
    assert max(distances) - min(distances) > 0.02, "near starts spread over their range"


def test_the_start_changes_nothing_else_and_home_stays_home(env):
    home = np.asarray(env.config.sim.home_tcp)
    fresh = ArmGraspEnv()
    try:
        obs_plain, tcp_plain, cube_plain = _start(fresh, 5)
    finally:
        fresh.close()
    obs_home, tcp_home, _ = _start(env, 5, HOME)
    _, tcp_near, cube_near = _start(env, 5, NEAR)
    np.testing.assert_array_equal(obs_plain, obs_home)
    np.testing.assert_allclose(tcp_plain, home, atol=1e-3)
    np.testing.assert_array_equal(tcp_plain, tcp_home)
    np.testing.assert_array_equal(cube_near, cube_plain)  # the same object placement from the seed
    assert np.linalg.norm(tcp_near - home) > 0.05


def test_the_probability_holds_for_later_episodes_until_a_reset_sets_it(env):
    env.reset(seed=1, options=NEAR)
    _, tcp, cube = _start(env, None)  # an autoreset passes no options
    assert np.linalg.norm(tcp - cube) <= START_NEAR_DISTANCE[1] + 2e-3
    _start(env, 2, HOME)
    _, tcp, _ = _start(env, None)
    np.testing.assert_allclose(tcp, env.config.sim.home_tcp, atol=1e-3)


def test_the_share_of_near_starts_follows_the_probability():
    env = ArmGraspEnv(EnvConfig(start_near_probability=0.5))
    try:
        near = 0
        for seed in range(40):
            _, tcp, cube = _start(env, seed)
            near += int(np.linalg.norm(tcp - cube) <= START_NEAR_DISTANCE[1] + 2e-3)
    finally:
        env.close()
    assert 10 <= near <= 30, near  # binomial(40, 0.5): outside this 1e-3 of the time


def test_a_near_episode_is_the_same_function_of_its_seed():
    first, second = ArmGraspEnv(), ArmGraspEnv()
    actions = np.random.default_rng(3).uniform(-1, 1, (10, 3)).astype(np.float32)
    try:
        traces = []
        for env in (first, second):
            obs, info = env.reset(seed=9, options=NEAR)
            trace = [(obs, info["dis"])]
            for action in actions:
                obs, _, terminated, truncated, info = env.step(action)
                trace.append((obs, info["dis"]))
                if terminated or truncated:
                    break
            traces.append(trace)
    finally:
        first.close()
        second.close()
    assert len(traces[0]) == len(traces[1])
    for (obs_a, dis_a), (obs_b, dis_b) in zip(*traces, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert dis_a == dis_b


def test_offsets_keep_their_draws_at_every_probability():
    for seed in range(50):
        sure = _start_offset(np.random.default_rng(seed), 1.0)
        maybe = _start_offset(np.random.default_rng(seed), 0.5)
        assert sure is not None
        assert maybe is None or np.array_equal(maybe, sure)
        distance = np.linalg.norm(sure)
        assert START_NEAR_DISTANCE[0] <= distance <= START_NEAR_DISTANCE[1]
        assert sure[2] >= distance * math.sin(math.pi / 4) - 1e-12
    assert _start_offset(np.random.default_rng(0), 0.0) is None


@pytest.mark.parametrize("value", [1.5, -0.1, math.nan, "half", None])
def test_a_bad_probability_is_refused_by_name(env, value):
    with pytest.raises(InvalidConfig, match="start_near_probability"):
        env.reset(seed=0, options={"start_near_probability": value})
    env.reset(seed=0)  # the env goes on
    if isinstance(value, float):
        with pytest.raises(InvalidConfig, match="start_near_probability"):
            EnvConfig(start_near_probability=value)


# The simulator ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim():
    driver = SimDriver()
    driver.connect()
    driver.activate()
    yield driver
    driver.disconnect()


def test_the_simulator_starts_the_tcp_at_the_offset_and_holds_it(sim):
    offset = np.array([0.03, -0.02, 0.1])
    sim.reset(4, start_offset=offset)
    cube = sim.object_pose()[:3, 3]
    np.testing.assert_allclose(sim.tcp_pose()[:3, 3], cube + offset, atol=1e-4)
    start = sim.read_state().positions.copy()
    sim.step()
    np.testing.assert_allclose(sim.read_state().positions, start, atol=1e-3)  # held, not falling


def test_a_start_beyond_the_workspace_box_is_kept_inside_it(sim):
    sim.reset(4, start_offset=np.array([0.0, 0.0, 2.0]))
    tcp = sim.tcp_pose()[:3, 3]
    assert tcp[2] == pytest.approx(WORKSPACE.high[2] - START_INSET, abs=1e-4)


def test_an_unreachable_start_falls_back_to_home(sim, monkeypatch):
    solve = sim.world.positions_at
    # Only the start's solve (at the home yaw) fails; the placement's reach checks pass a yaw.
    monkeypatch.setattr(
        sim.world, "positions_at", lambda position, yaw=None: None if yaw is None else solve(position, yaw)
    )
    sim.reset(4, start_offset=np.array([0.0, 0.0, 0.1]))
    np.testing.assert_allclose(sim.tcp_pose()[:3, 3], sim.config.home_tcp, atol=1e-3)


# Training ---------------------------------------------------------------------------------------


def test_the_schedule_falls_from_all_to_none():
    config = TrainConfig(curriculum_epochs=4)
    assert [start_near_probability(config, e) for e in range(6)] == [1.0, 0.75, 0.5, 0.25, 0.0, 0.0]
    assert start_near_probability(TrainConfig(), 0) is None
    with pytest.raises(InvalidConfig, match="curriculum_epochs"):
        TrainConfig(curriculum_epochs=-1)


def test_a_curriculum_run_starts_near_logs_its_schedule_and_resumes_alike(tmp_path):
    base = _config(tmp_path / "plain", env_id=ENV, epochs=3, num_envs=2, steps_per_epoch=128)
    plain = train(base).rows
    curriculum = dataclasses.replace(base, curriculum_epochs=2, out_dir=tmp_path / "curriculum")
    rows = train(curriculum).rows
    assert [row["start_near"] for row in rows] == [1.0, 0.5, 0.0]
    assert [row["start_near"] for row in plain] == [0.0, 0.0, 0.0]
    # Every episode of the first epoch starts on the target, in both envs (one in a worker).
    assert rows[0]["length_mean"] < plain[0]["length_mean"] / 2
    assert rows[0]["success_rate"] > plain[0]["success_rate"] + 0.3

    broken = dataclasses.replace(curriculum, out_dir=tmp_path / "broken", epochs=2)
    train(broken)
    resumed = train(dataclasses.replace(broken, epochs=3, resume=True)).rows
    assert _comparable(resumed) == _comparable(rows)
