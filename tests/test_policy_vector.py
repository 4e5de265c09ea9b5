import functools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import point_env
import pytest

from stack.policy.exceptions import InvalidConfig, PolicyError
from stack.policy.vector import _PIPE, InlineVectorEnv, make_vector_env

POINT = "point_env:PointTarget-v0"
STEPS = 60


def make_point() -> gym.Env:
    return gym.make(POINT)


class RaisesOnSignal(gym.Wrapper):
    """Raises in ``step`` when the action's unused third component is above 0.9."""

    def step(self, action):
        if action[2] > 0.9:
            raise RuntimeError("the signal action")
        return self.env.step(action)


def make_raising() -> gym.Env:
    return RaisesOnSignal(gym.make(POINT))


def make_other_spaces() -> gym.Env:
    return gym.make("CartPole-v1")


def _assert_same(a, b) -> None:
    """Equal nested step outputs: tuples, dicts, arrays, object arrays of arrays (final_obs)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b)
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert b.dtype == object and a.shape == b.shape
        for x, y in zip(a, b, strict=True):
            assert (x is None) == (y is None)
            if x is not None:
                _assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)
        assert np.asarray(a).dtype == np.asarray(b).dtype


def test_steps_equal_gymnasiums_async_vector_env_with_same_step_autoreset():
    ours = make_vector_env(make_point, 3)
    theirs = gym.vector.AsyncVectorEnv([make_point] * 3, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    rng = np.random.default_rng(0)
    ended = 0
    try:
        _assert_same(ours.reset(seed=[5, 6, 7]), theirs.reset(seed=[5, 6, 7]))
        assert ours.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
        assert ours.observation_space == theirs.observation_space
        assert ours.action_space == theirs.action_space
        for _ in range(STEPS):
            actions = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
            mine, gyms = ours.step(actions), theirs.step(actions)
            for x, y in zip(mine, gyms, strict=True):
                _assert_same(x, y)
            ended += int(np.sum(mine[2] | mine[3]))
    finally:
        ours.close()
        theirs.close()
    assert ended >= 3  # the autoreset path ran, with final_obs and final_info


def make_frozen_lake() -> gym.Env:
    return gym.make("FrozenLake-v1")


@pytest.mark.parametrize(
    ("make_env", "actions"),
    [
        # float64 rows for a float32 Box: pickled, and the worker gets them as they were sent
        (make_point, lambda rng: rng.uniform(-1, 1, (2, 3))),
        # float32 observations cross as raw bytes; Discrete actions are pickled
        (make_other_spaces, lambda rng: rng.integers(0, 2, 2)),
        # Discrete observations and actions: everything pickled
        (make_frozen_lake, lambda rng: rng.integers(0, 4, 2)),
    ],
    ids=["float64-actions", "float-observations", "discrete-spaces"],
)
def test_steps_outside_the_raw_byte_path_equal_gymnasiums(make_env, actions) -> None:
    """Observations and actions that are not arrays of the env's Box spaces take the pickled path."""
    ours = make_vector_env(make_env, 2)
    theirs = gym.vector.AsyncVectorEnv([make_env] * 2, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    rng = np.random.default_rng(2)
    try:
        _assert_same(ours.reset(seed=4), theirs.reset(seed=4))
        for _ in range(40):
            action = actions(rng)
            _assert_same(ours.step(action), theirs.step(action))
    finally:
        ours.close()
        theirs.close()


@pytest.mark.parametrize("spin", [0.0, 1e-4])
def test_waits_longer_than_the_spin_block_and_give_the_same_steps(spin: float) -> None:
    """Pauses past the polling time between steps (as during an update) leave the steps as they were."""
    waiting, spinning = InlineVectorEnv([make_point] * 2, spin=spin), make_vector_env(make_point, 2)
    rng = np.random.default_rng(1)
    try:
        _assert_same(waiting.reset(seed=3), spinning.reset(seed=3))
        for k in range(6):
            actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
            if k % 2:
                time.sleep(0.01)  # longer than either side polls: both block, then wake
            _assert_same(waiting.step(actions), spinning.step(actions))
    finally:
        waiting.close()
        spinning.close()


def test_int_seed_gives_each_env_its_own_and_a_wrong_count_is_refused():
    envs = make_vector_env(make_point, 2)
    single = make_point()
    try:
        obs, _ = envs.reset(seed=11)
        np.testing.assert_array_equal(obs[1], single.reset(seed=12)[0])
        with pytest.raises(InvalidConfig, match="3 seeds for 2 envs"):
            envs.reset(seed=[1, 2, 3])
    finally:
        envs.close()
        single.close()


def test_a_workers_exception_names_the_env_and_its_traceback_and_the_envs_go_on():
    envs = InlineVectorEnv([make_raising] * 2)
    try:
        envs.reset(seed=0)
        with pytest.raises(PolicyError, match=r"env 1 \(in its worker process\) raised RuntimeError"):
            envs.step(np.array([[0, 0, 0], [0, 0, 1]], np.float32))
        with pytest.raises(RuntimeError, match="the signal action"):  # env 0 raises as it is
            envs.step(np.array([[0, 0, 1], [0, 0, 0]], np.float32))
        obs, rewards, *_ = envs.step(np.zeros((2, 3), np.float32))
        assert obs.shape == (2, 4, point_env.SIZE, point_env.SIZE)
        assert rewards.shape == (2,)
    finally:
        envs.close()


def test_a_killed_worker_is_reported_and_close_still_works(monkeypatch):
    monkeypatch.setenv(point_env.KILL_ENV_VAR, "2")
    envs = InlineVectorEnv([make_point, lambda: gym.make("point_env:PointTargetKilled-v0")])
    envs.reset(seed=0)
    envs.step(np.zeros((2, 3), np.float32))
    with pytest.raises(PolicyError, match=r"worker process of env 1 is gone \(exit code -9"):
        envs.step(np.zeros((2, 3), np.float32))
    envs.close()
    envs.close()
    with pytest.raises(PolicyError, match="closed"):
        envs.step(np.zeros((2, 3), np.float32))


def test_envs_with_other_spaces_are_refused():
    with pytest.raises(InvalidConfig, match="all envs must match"):
        InlineVectorEnv([make_point, make_other_spaces])


def test_one_env_needs_no_worker():
    envs = make_vector_env(make_point, 1)
    try:
        obs, _ = envs.reset(seed=3)
        assert obs.shape[0] == 1
        assert envs.step(np.zeros((1, 3), np.float32))[1].shape == (1,)
    finally:
        envs.close()


class BigInfo(gym.Wrapper):
    """Puts an array far bigger than a worker's shared block into every step's info."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "big": np.full(1 << 20, float(reward))}


def make_big_info() -> gym.Env:
    return BigInfo(gym.make(POINT))


@pytest.mark.timeout(60)  # a deadlock between the two sides hangs
def test_an_answer_too_big_for_the_shared_block_comes_whole_over_the_pipe():
    ours = InlineVectorEnv([make_big_info] * 2)
    theirs = gym.vector.AsyncVectorEnv([make_big_info] * 2, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    try:
        rng = np.random.default_rng(4)
        _assert_same(ours.reset(seed=2), theirs.reset(seed=2))
        for _ in range(25):  # an episode ends on the way: final_obs and final_info come along
            actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
            _assert_same(ours.step(actions), theirs.step(actions))
    finally:
        ours.close()
        theirs.close()


PARENT = """
import sys, time
sys.path.insert(0, {tests!r})
import gymnasium as gym, numpy as np, point_env
from stack.policy.vector import InlineVectorEnv
envs = InlineVectorEnv([lambda: gym.make("point_env:PointTarget-v0")] * 2)
envs.reset(seed=0)
envs.step(np.zeros((2, 3), np.float32))
print(envs._workers[0].process.pid, flush=True)
time.sleep(60)
"""


def test_a_worker_leaves_when_its_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT.format(tests=str(Path(__file__).parent)))
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and _running(worker):
            time.sleep(0.05)
        assert not _running(worker), "the worker outlived its parent"
    finally:
        parent.kill()


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.timeout(60)  # a deadlock between the two sides hangs
def test_a_command_bigger_than_a_pipe_holds_reaches_the_worker():
    big, plain = InlineVectorEnv([make_point] * 2), InlineVectorEnv([make_point] * 2)
    try:
        obs, _ = big.reset(seed=1, options={"unused": np.zeros(1 << 18)})  # 2 MB; a pipe holds 64 kB
        np.testing.assert_array_equal(obs, plain.reset(seed=1)[0])
    finally:
        big.close()
        plain.close()


def _where_and_what(env: gym.Env, size: int) -> tuple[int, int, np.ndarray]:
    """(process id, the env's observation size, an array of ``size`` bytes from the env's reset)."""
    obs, _ = env.reset(seed=size)
    return os.getpid(), int(np.asarray(obs).size), np.full(size, obs.flat[0], np.uint8)


def _raise_in(env: gym.Env, message: str) -> None:
    raise RuntimeError(message)


@pytest.mark.timeout(60)
def test_call_each_runs_each_call_in_its_envs_process_and_returns_in_order():
    envs = make_vector_env(make_point, 3)
    try:
        # The second answer does not fit the shared block and comes over the pipe.
        sizes = [10, 3 << 20, 20]
        results = envs.call_each([functools.partial(_where_and_what, size=s) for s in sizes])
        pids = [pid for pid, _, _ in results]
        assert pids[0] == os.getpid()
        assert len(set(pids)) == 3
        assert [len(array) for _, _, array in results] == sizes
        assert all(size == 4 * point_env.SIZE * point_env.SIZE for _, size, _ in results)
        with pytest.raises(InvalidConfig, match="2 calls for 3 envs"):
            envs.call_each([functools.partial(_where_and_what, size=1)] * 2)
    finally:
        envs.close()


@pytest.mark.timeout(60)
def test_a_call_that_raises_names_its_env_and_the_envs_go_on():
    envs = make_vector_env(make_point, 2)
    try:
        calls: list[Callable[[gym.Env], Any]] = [
            functools.partial(_where_and_what, size=1),
            functools.partial(_raise_in, message="no rollout"),
        ]
        raised = r"env 1 \(in its worker process\) raised RuntimeError\('no rollout'"
        with pytest.raises(PolicyError, match=raised):
            envs.call_each(calls)
        with pytest.raises(RuntimeError, match="here too"):  # env 0 raises as it is
            envs.call_each([functools.partial(_raise_in, message="here too"), calls[0]])
        envs.reset(seed=0)
        obs, *_ = envs.step(np.zeros((2, 3), np.float32))
        assert obs.shape == (2, 4, point_env.SIZE, point_env.SIZE)
    finally:
        envs.close()


def test_a_worker_whose_pipe_closes_ends_quietly():
    """The parent's end of the pipe goes away while the worker waits on it: exit 0, no traceback."""
    envs = InlineVectorEnv([make_point] * 2)
    worker = envs._workers[0]
    try:
        worker.head[0] = _PIPE  # the next command comes on the pipe
        worker.channel.go.release()
        time.sleep(0.2)
        worker.pipe.close()
        worker.process.join(10)
        assert worker.process.exitcode == 0
    finally:
        envs.close()


def _missing_file_env() -> gym.Env:
    open("/nonexistent/stack-test/env.cfg")  # an env whose set-up fails on a file
    raise AssertionError("unreachable")


def test_an_env_that_cannot_be_made_for_a_missing_file_says_so():
    """An OSError while the env is made is the env's failure, reported, not a parent gone away."""
    with pytest.raises(PolicyError, match=r"env 1 .*FileNotFoundError"):
        InlineVectorEnv([make_point, _missing_file_env])
