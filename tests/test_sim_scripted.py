import numpy as np
import pytest

from stack.drivers.interface import JointCommand
from stack.sim_dart.config import OBJECT_PRESETS, PhysicsConfig, SimConfig
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.reach import TcpIk
from stack.sim_dart.scripted import GraspConfig, scripted_grasp

SEEDS = range(10)


@pytest.fixture(scope="module")
def driver():
    with SimDriver(seed=0) as sim:
        sim.activate()
        yield sim


@pytest.fixture(scope="module")
def ik() -> TcpIk:
    return TcpIk()


@pytest.mark.parametrize("seed", SEEDS)
def test_the_scripted_grasp_lifts_and_holds_the_cube(driver: SimDriver, ik: TcpIk, seed: int) -> None:
    driver.reset(seed)
    start = driver.object_pose()[:3, 3]
    report = scripted_grasp(driver, ik=ik)
    names = [phase.name for phase in report.phases]
    assert names == ["approach", "descend", "close", "lift", "hold"]
    lift, hold = report.phases[-2], report.phases[-1]
    assert report.success, report.summary()
    assert report.lift == pytest.approx(0.10, abs=0.005)
    # The cube went up with the hand and stayed in it for the whole hold.
    assert lift.held and hold.held
    np.testing.assert_allclose(hold.object - hold.tcp, lift.object - lift.tcp, atol=2e-3)
    np.testing.assert_allclose(hold.object[:2], start[:2], atol=5e-3)


def test_the_held_cube_follows_a_sideways_carry(driver: SimDriver, ik: TcpIk) -> None:
    driver.reset(3)
    assert scripted_grasp(driver, GraspConfig(hold_time=0.2), ik=ik).success
    state = driver.sim_state()
    offset = state.object_pose[:3, 3] - state.tcp_pose[:3, 3]
    target = state.tcp_pose[:3, 3] + (0.0, 0.15, 0.05)
    q = state.positions
    for k in range(1, 51):  # 15 cm sideways and 5 cm up in 1 s
        step = state.tcp_pose[:3, 3] + (target - state.tcp_pose[:3, 3]) * k / 50
        q = ik.solve(step, state.tcp_pose[:3, :3], q).positions
        driver.send(JointCommand(q, 0.0))
        driver.step()
    for _ in range(25):
        driver.step()
    after = driver.sim_state()
    assert after.held
    np.testing.assert_allclose(after.tcp_pose[:3, 3], target, atol=2e-3)
    np.testing.assert_allclose(after.object_pose[:3, 3] - after.tcp_pose[:3, 3], offset, atol=3e-3)


def test_an_open_gripper_lifts_nothing(driver: SimDriver, ik: TcpIk) -> None:
    driver.reset(5)
    start = driver.object_pose()[:3, 3]
    report = scripted_grasp(driver, GraspConfig(hold_time=0.2, grip=1.0), ik=ik)
    assert not report.success
    assert not report.phases[-1].held
    np.testing.assert_allclose(driver.object_pose()[:3, 3], start, atol=2e-3)


@pytest.mark.parametrize("name", ["cylinder", "sphere", "small_cube"])
def test_other_objects_are_grasped_too(ik: TcpIk, name: str) -> None:
    with SimDriver(config=SimConfig(object=OBJECT_PRESETS[name]), seed=21) as sim:
        sim.activate()
        report = scripted_grasp(sim, GraspConfig(hold_time=0.5), ik=ik)
    assert report.success, report.summary()


def test_phases_last_their_times_when_the_period_rounds_to_whole_physics_steps(ik: TcpIk) -> None:
    # 20 ms in 6 ms physics steps: each step() simulates 3 steps, 18 ms.
    physics = PhysicsConfig(time_step=0.006, control_period=0.02)
    with SimDriver(config=SimConfig(physics=physics), seed=0) as sim:
        sim.activate()
        assert sim.control_period == pytest.approx(0.018)
        config = GraspConfig(close_time=0.5, hold_time=1.0)
        report = scripted_grasp(sim, config, ik=ik)
    times = {phase.name: phase.time for phase in report.phases}
    half_step = sim.control_period / 2
    assert times["close"] - times["descend"] == pytest.approx(config.close_time, abs=half_step)
    assert times["hold"] - times["lift"] == pytest.approx(config.hold_time, abs=half_step)
    assert report.success, report.summary()
