"""The bus's grasp task: a grasp paced a control period per tick is the grasp run within one step."""

import numpy as np
import pytest
from test_policy_env_rewards import HOVER, lower_tcp

from stack.bus.arm_node import DrivingTask
from stack.policy.task import GraspTask


def reached(paced: bool) -> GraspTask:
    """A task whose next ``after_step`` finds the TCP 7 mm above the cube's centre: a reach."""
    task = GraspTask()
    task.paced = paced
    task.reset(seed=0)
    lower_tcp(task.env, HOVER)
    tcp = task.env.sim.tcp_pose()[:3, 3]
    task.env.sim.world.place_object(float(tcp[0]), float(tcp[1]))
    return task


def test_a_paced_grasp_is_the_grasp_within_one_step() -> None:
    atomic, paced = reached(paced=False), reached(paced=True)
    assert isinstance(paced, DrivingTask)
    whole = atomic.after_step(atomic.env.sim.read_state())
    assert whole is not None and whole["outcome"] == "reached" and whole["success"]
    assert not atomic.driving
    ticks = 0
    info = paced.after_step(paced.env.sim.read_state())
    while info is None:
        assert paced.driving and ticks < 1000, "the paced grasp did not end"
        paced.env.sim.step()  # what the real-time arm node does each tick, publishing between
        ticks += 1
        info = paced.after_step(paced.env.sim.read_state())
    assert info == whole  # lift, held and success to the last bit
    assert ticks > 20 and not paced.driving
    np.testing.assert_array_equal(paced.env.sim.read_state().positions, atomic.env.sim.read_state().positions)
    np.testing.assert_array_equal(paced.env.sim.object_pose(), atomic.env.sim.object_pose())
    atomic.env.close()
    paced.env.close()


def test_an_aborted_grasp_ends_the_episode_unsuccessfully() -> None:
    task = reached(paced=True)
    assert task.after_step(task.env.sim.read_state()) is None
    for _ in range(5):
        task.env.sim.step()
        assert task.after_step(task.env.sim.read_state()) is None
    info = task.abort("estop")
    assert info["success"] is False and info["aborted"] == "estop" and info["outcome"] == "reached"
    assert not task.driving
    task.reset(seed=1)  # the next episode starts as any other
    assert task.after_step(task.env.sim.read_state()) is None and task.steps == 1
    task.env.close()


@pytest.mark.parametrize("paced", [False, True])
def test_the_next_reset_ends_a_grasp_under_way(paced: bool) -> None:
    task = reached(paced)
    task.after_step(task.env.sim.read_state())
    task.reset(seed=2)
    assert not task.driving and task.steps == 0
    task.env.close()
