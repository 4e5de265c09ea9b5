import numpy as np
import pytest

from stack.drivers.interface import ArmDriver, DriverError, JointCommand, LifecycleError, LifecycleState
from stack.drivers.registry import make_driver
from stack.robot.dh import JOINT_LIMITS
from stack.sim_dart.config import PhysicsConfig, RandomizationConfig, SimConfig
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.exceptions import SimConfigError


@pytest.fixture(scope="module")
def driver():
    with SimDriver(seed=0) as sim:
        yield sim


def test_the_registry_builds_the_simulator() -> None:
    sim = make_driver("sim", seed=3)
    assert isinstance(sim, SimDriver) and isinstance(sim, ArmDriver)
    assert sim.state is LifecycleState.UNCONFIGURED and not sim.connected
    with pytest.raises(LifecycleError, match="connect"):
        sim.read_state()


def test_commands_need_an_active_driver_and_are_clipped(driver: SimDriver) -> None:
    driver.reset(0)
    driver.deactivate()
    q = driver.read_state().positions
    with pytest.raises(LifecycleError, match="activate"):
        driver.send(JointCommand(q, 1.0))
    driver.activate()
    wild = q.copy()
    wild[0] = 10.0
    sent = driver.send(JointCommand(wild, 3.0))
    assert sent.positions[0] == pytest.approx(JOINT_LIMITS[0]) and sent.gripper == 1.0
    with pytest.raises(DriverError, match="NaN"):
        driver.send(JointCommand(np.full(6, np.nan), 0.5))


def test_an_inactive_arm_holds_its_last_set_point(driver: SimDriver) -> None:
    driver.reset(0)
    driver.activate()
    goal = driver.read_state().positions + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    driver.send(JointCommand(goal, 0.5))
    driver.deactivate()
    for _ in range(50):
        driver.step()
    state = driver.read_state()
    np.testing.assert_allclose(state.positions, goal, atol=1e-3)
    assert state.gripper == pytest.approx(0.5, abs=0.01)
    assert state.stamp == pytest.approx(50 * driver.config.physics.control_period)
    driver.activate()


def test_reset_restarts_time_and_the_episode_from_the_seed(driver: SimDriver) -> None:
    first = driver.reset(8)
    driver.activate()
    driver.send(JointCommand(first.positions + 0.2, 0.0))
    for _ in range(10):
        driver.step()
    again = driver.reset(8)
    assert again.time == 0.0 and driver.episode_seed == 8
    np.testing.assert_array_equal(again.positions, first.positions)
    np.testing.assert_array_equal(again.object_pose, first.object_pose)
    # Without a seed the driver draws the next one from its own sequence.
    seeds = {driver.reset().object_pose[0, 3] for _ in range(3)}
    assert len(seeds) == 3


def test_state_read_outs_agree(driver: SimDriver) -> None:
    driver.reset(2)
    state = driver.sim_state()
    np.testing.assert_array_equal(state.tcp_pose, driver.tcp_pose())
    np.testing.assert_array_equal(state.object_pose, driver.object_pose())
    assert state.held is driver.is_held() is False
    assert state.contacts == () or all(c.depth >= 0 for c in state.contacts)
    joint = driver.read_state()
    np.testing.assert_array_equal(joint.positions, state.positions)


def test_render_returns_both_cameras_at_their_configured_size(driver: SimDriver) -> None:
    for name in ("scene", "wrist"):
        rgb, depth = driver.render(name)
        assert rgb.shape == (84, 84, 3) and rgb.dtype == np.uint8
        assert depth.shape == (84, 84) and depth.dtype == np.float32
        assert np.all(depth > 0) and np.all(np.isfinite(depth))
    with pytest.raises(SimConfigError, match="unknown camera"):
        driver.render("thermal")


def test_randomisation_is_off_by_default_and_seeded_when_on() -> None:
    plain = SimDriver(seed=4)
    varied = SimDriver(config=SimConfig(randomization=RandomizationConfig.all_on()), seed=4)
    with plain, varied:
        nominal = plain.camera("scene")
        plain.reset(9)
        np.testing.assert_array_equal(plain.camera("scene").world_from_camera, nominal.world_from_camera)
        varied.reset(9)
        moved = varied.camera("scene").world_from_camera
        assert 0.0 < np.abs(moved[:3, 3] - nominal.world_from_camera[:3, 3]).max() <= 0.02 + 1e-9
        first, second = varied.render("scene")[0], varied.render("scene")[0]
        assert not np.allclose(first, plain.render("scene")[0], atol=20)
        # Noise differs frame to frame, but the sequence repeats with the seed.
        assert not np.array_equal(first, second)
        varied.reset(9)
        np.testing.assert_array_equal(varied.render("scene")[0], first)
        np.testing.assert_array_equal(varied.camera("scene").world_from_camera, moved)


def test_a_step_advances_the_control_period_in_whole_physics_steps() -> None:
    physics = PhysicsConfig(time_step=0.006, control_period=0.05)  # the task's: 8 steps, 48 ms
    with SimDriver(config=SimConfig(physics=physics), seed=0) as sim:
        assert sim.control_period == pytest.approx(0.048)
        sim.reset(0)
        for _ in range(5):
            sim.step()
        assert sim.read_state().stamp == pytest.approx(5 * sim.control_period)


def test_bad_seeds_and_start_offsets_are_refused_and_change_nothing(driver: SimDriver) -> None:
    with pytest.raises(SimConfigError, match=r"SimDriver seed must be an integer >= 0, got -1"):
        SimDriver(seed=-1)
    driver.reset(6)
    pose = driver.object_pose()
    for seed in (-1, 1.7, "3"):
        with pytest.raises(SimConfigError, match="reset seed must be an integer >= 0"):
            driver.reset(seed)  # type: ignore[arg-type]
    for offset in ([np.nan, 0.0, 0.0], np.zeros(2), [0.0, np.inf, 0.0], "up"):
        with pytest.raises(
            SimConfigError, match=r"start_offset must be 3 finite values.*None to start from home"
        ):
            driver.reset(0, start_offset=offset)  # type: ignore[arg-type]
    assert driver.episode_seed == 6
    np.testing.assert_array_equal(driver.object_pose(), pose)
    # numpy integers are seeds too.
    driver.reset(np.int64(6))  # type: ignore[arg-type]
    np.testing.assert_array_equal(driver.object_pose(), pose)
