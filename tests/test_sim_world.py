import dartpy as dart
import numpy as np
import pytest

from stack.robot.dh import JOINT_LIMITS
from stack.robot.scene import WORKSPACE
from stack.robot.urdf import FINGER_TRAVEL, FINGER_VELOCITY, JOINT_EFFORT_LIMITS, JOINT_VELOCITY_LIMITS
from stack.sim_dart.config import OBJECT_PRESETS, ObjectConfig, PhysicsConfig, SimConfig
from stack.sim_dart.exceptions import SimConfigError
from stack.sim_dart.reach import TcpIk, down_rotation
from stack.sim_dart.world import ArmWorld, object_height


@pytest.fixture(scope="module")
def world() -> ArmWorld:
    return ArmWorld()


def test_the_arm_is_welded_to_the_world_and_servo_driven(world: ArmWorld) -> None:
    assert world.arm.getRootJoint().getType() == "WeldJoint"
    for joint in (*world.arm_joints, *world.finger_joints):
        assert joint.getActuatorType() == dart.dynamics.ActuatorType.SERVO
    np.testing.assert_allclose(np.asarray(world.arm.getForceUpperLimits())[:6], JOINT_EFFORT_LIMITS)
    # The URDF's pure frames carry no dummy kilograms at the wrist.
    for name in ("flange", "tcp", "wrist_camera"):
        assert world.arm.getBodyNode(name).getMass() < 0.01


def test_home_pose_puts_the_gripper_down_above_the_table(world: ArmWorld) -> None:
    state = world.reset(seed=0)
    np.testing.assert_allclose(state.tcp_pose[:3, 3], world.config.home_tcp, atol=1e-4)
    np.testing.assert_allclose(state.tcp_pose[:3, 2], (0.0, 0.0, -1.0), atol=1e-4)
    assert state.gripper == pytest.approx(1.0)
    np.testing.assert_allclose(state.fingers, FINGER_TRAVEL)


def test_tcp_pose_agrees_with_pinocchio(world: ArmWorld) -> None:
    q = np.array([0.3, -0.2, 1.0, 0.4, -0.9, 0.5])
    world.reset(positions=q)
    np.testing.assert_allclose(world.tcp_pose(), TcpIk().forward(q), atol=1e-9)


def test_the_arm_holds_its_pose_against_gravity(world: ArmWorld) -> None:
    state = world.reset(seed=0)
    world.step(steps=250)  # 1 s
    np.testing.assert_allclose(world.joint_positions(), state.positions, atol=1e-3)
    np.testing.assert_allclose(world.joint_velocities(), 0.0, atol=1e-3)


def test_servos_track_a_set_point_within_the_speed_limits(world: ArmWorld) -> None:
    start = world.reset(seed=0).positions
    goal = start + np.array([0.3, -0.2, 0.2, 0.5, -0.3, 0.6])
    world.set_targets(goal, 0.3)
    peak = np.zeros(6)
    for _ in range(50):  # 2 s
        world.step()
        peak = np.maximum(peak, np.abs(world.joint_velocities()))
    np.testing.assert_allclose(world.joint_positions(), goal, atol=2e-3)
    assert world.gripper_opening() == pytest.approx(0.3, abs=0.01)
    limits = np.asarray(JOINT_VELOCITY_LIMITS)
    assert np.all(peak <= limits * 1.01)
    assert np.any(peak > 0.5 * limits), "the move should reach the speed limit of some joint"


class RecordingSkeleton:
    """Stands in for the arm's skeleton: records the positions it reports and the commands it is given."""

    def __init__(self, skeleton: dart.dynamics.Skeleton) -> None:
        self.skeleton = skeleton
        self.positions: list[np.ndarray] = []
        self.commands: list[np.ndarray] = []

    def getPositions(self) -> np.ndarray:
        q = self.skeleton.getPositions()
        self.positions.append(np.array(q))
        return q

    def setCommands(self, commands: np.ndarray) -> None:
        self.commands.append(np.array(commands))
        self.skeleton.setCommands(commands)

    def __getattr__(self, name: str) -> object:
        return getattr(self.skeleton, name)


def test_every_physics_step_sets_the_servo_law_as_commands(world: ArmWorld) -> None:
    world.reset(seed=0)
    # The fingers apart from each other, so that the centring term works; the arm's set-point far
    # enough for some joints to saturate at their speed limits.
    q = np.asarray(world.arm.getPositions()).copy()
    q[6:] = (0.04, 0.01)
    world.arm.setPositions(q)
    world.set_targets(world.home_positions + np.array([1.0, -0.5, 0.02, -0.8, 0.5, 0.01]), 0.2)
    recorder = RecordingSkeleton(world.arm)
    world.arm = recorder  # a stand-in with the methods the step calls
    try:
        world.step(steps=30)
    finally:
        world.arm = recorder.skeleton
    physics = world.config.physics
    gain = np.array([physics.arm_gain] * 6 + [physics.finger_gain] * 2)
    limit = np.array([*JOINT_VELOCITY_LIMITS, FINGER_VELOCITY, FINGER_VELOCITY])
    target = np.array([*(world.home_positions + np.array([1.0, -0.5, 0.02, -0.8, 0.5, 0.01])), 0.0, 0.0])
    target[6:] = 0.2 * FINGER_TRAVEL
    assert len(recorder.commands) == len(recorder.positions) == 30
    saturated = False
    for q, command in zip(recorder.positions, recorder.commands, strict=True):
        expected = np.clip(gain * (target - q), -limit, limit)
        centring = physics.finger_centring_gain * (q[6] - q[7]) / 2.0
        expected[6] -= centring
        expected[7] += centring
        np.testing.assert_array_equal(command, np.clip(expected, -limit, limit))
        saturated |= bool(np.any(np.abs(command[:6]) == limit[:6]))
    assert saturated, "the set-point should be far enough to saturate a joint"


def test_a_set_point_beyond_a_limit_stops_at_the_limit(world: ArmWorld) -> None:
    q = world.reset(seed=0).positions.copy()
    q[3] = JOINT_LIMITS[3] - 0.05
    world.reset(positions=q)
    target = q.copy()
    target[3] = JOINT_LIMITS[3] + 0.5
    world.set_targets(target, 1.0)
    world.step(steps=200)
    assert world.joint_positions()[3] <= JOINT_LIMITS[3] + 1e-3
    assert world.joint_positions()[3] > JOINT_LIMITS[3] - 0.01


def test_joint_torques_stay_within_the_effort_limits(world: ArmWorld) -> None:
    world.reset(seed=0)
    # A fast move up and round, touching nothing: the constraint forces are the servos' alone.
    world.set_targets(world.home_positions + np.array([1.0, -0.5, -0.3, 0.8, 0.5, 1.0]), 0.0)
    saturated = np.zeros(6, dtype=bool)
    for _ in range(100):
        world.physics_step()
        assert not any(
            c.involves(name) for c in world.contacts() for name in world.config.physics.collide_bodies
        )
        forces = np.abs(np.asarray(world.arm.getConstraintForces())[:6])
        assert np.all(forces <= np.asarray(JOINT_EFFORT_LIMITS) * 1.001)
        saturated |= forces >= np.asarray(JOINT_EFFORT_LIMITS) * 0.999
    assert saturated[:3].any(), "the move should need the full effort of a main axis"


def test_placement_is_seeded_on_the_table_inside_the_box_and_reachable(world: ArmWorld) -> None:
    margin = world.config.object.margin
    ik = TcpIk()
    for seed in range(20):
        pose = world.reset(seed=seed).object_pose
        again = world.reset(seed=seed).object_pose
        np.testing.assert_array_equal(pose, again)
        x, y, z = pose[:3, 3]
        assert WORKSPACE.low[0] + margin <= x <= WORKSPACE.high[0] - margin
        assert WORKSPACE.low[1] + margin <= y <= WORKSPACE.high[1] - margin
        assert z == pytest.approx(0.02)
        assert ik.solve(pose[:3, 3], down_rotation(0.0), world.home_positions).converged
    assert not np.allclose(world.reset(seed=1).object_pose, world.reset(seed=2).object_pose)


def test_the_far_corner_is_not_drawn_when_out_of_reach(world: ArmWorld) -> None:
    # With the gripper pointing down the arm cannot reach the box's far corner at table height.
    assert not world.reachable(np.array([WORKSPACE.high[0], WORKSPACE.high[1], 0.02]))


def test_a_resting_object_touches_the_table_and_is_not_held(world: ArmWorld) -> None:
    world.reset(seed=3)
    world.step()
    state = world.state()
    assert any(contact.involves("object", "table") for contact in state.contacts)
    assert not state.held
    for contact in state.contacts:
        np.testing.assert_allclose(np.linalg.norm(contact.normal), 1.0, atol=1e-6)
    # It stays where it was put.
    np.testing.assert_allclose(state.object_pose[:3, 3], world.reset(seed=3).object_pose[:3, 3], atol=1e-4)


@pytest.mark.parametrize("name", sorted(OBJECT_PRESETS))
def test_every_object_preset_rests_on_the_table(name: str) -> None:
    config = OBJECT_PRESETS[name]
    world = ArmWorld(SimConfig(object=config))
    world.reset(seed=5)
    world.step(steps=100)
    assert world.object_pose()[2, 3] == pytest.approx(object_height(config) / 2, abs=1e-3)


def test_bad_configurations_are_refused_with_the_fix() -> None:
    with pytest.raises(SimConfigError, match="collision detector"):
        ArmWorld(SimConfig(physics=PhysicsConfig(collision_detector="havok")))
    with pytest.raises(SimConfigError, match="object shape"):
        ArmWorld(SimConfig(object=ObjectConfig(shape="torus")))
    with pytest.raises(SimConfigError, match="fingers"):
        ObjectConfig(size=(0.1, 0.1, 0.1))
    with pytest.raises(SimConfigError, match="time_step"):
        PhysicsConfig(time_step=0.05)
    with pytest.raises(SimConfigError, match="reach"):
        ArmWorld(SimConfig(home_tcp=(2.0, 0.0, 0.3)))


def test_joint_angles_outside_the_dh_ranges_are_refused_by_name() -> None:
    with pytest.raises(SimConfigError, match=r"home_positions: joint_1 = 3\.5 rad is outside its range"):
        ArmWorld(SimConfig(home_positions=(3.5, 0.0, 0.0, 0.0, 0.0, 0.0)))


def test_reset_refuses_positions_outside_the_joint_ranges_and_changes_nothing(world: ArmWorld) -> None:
    before = world.reset(seed=0)
    q = before.positions.copy()
    q[3] = JOINT_LIMITS[3] + 0.01
    with pytest.raises(
        SimConfigError, match=r"reset positions: joint_4 = .* outside its range.*JOINT_LIMITS"
    ):
        world.reset(positions=q)
    np.testing.assert_array_equal(world.joint_positions(), before.positions)
    with pytest.raises(SimConfigError, match="6 finite joint angles"):
        world.reset(positions=np.full(6, np.nan))
    q[3] = JOINT_LIMITS[3]  # the limit itself lies in the range
    np.testing.assert_allclose(world.reset(positions=q).positions, q)


def test_unseeded_resets_follow_the_worlds_own_sequence(world: ArmWorld) -> None:
    def placements(w: ArmWorld) -> list[tuple[np.ndarray, int]]:
        out = []
        for _ in range(3):
            pose = w.reset().object_pose
            out.append((pose, w.placement_seed))
        return out

    first, second = placements(ArmWorld()), placements(ArmWorld())
    for (pose_a, seed_a), (pose_b, seed_b) in zip(first, second, strict=True):
        np.testing.assert_array_equal(pose_a, pose_b)
        assert seed_a == seed_b
        # The seed drawn is reported and gives the placement back.
        np.testing.assert_array_equal(world.reset(seed=seed_a).object_pose, pose_a)
    assert len({pose[0, 3] for pose, _ in first}) == 3, "the sequence advances with each reset"
    # Seeded resets are the seed's alone, whatever unseeded ones came before.
    np.testing.assert_array_equal(world.reset(seed=7).object_pose, ArmWorld().reset(seed=7).object_pose)
    with pytest.raises(SimConfigError, match="integer >= 0"):
        world.reset(seed=-1)


NAN = float("nan")


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: PhysicsConfig(time_step=NAN), "time_step"),
        (lambda: PhysicsConfig(control_period=NAN), "control_period must be a finite"),
        (lambda: PhysicsConfig(control_period=float("inf")), "control_period must be a finite"),
        (lambda: PhysicsConfig(arm_gain=NAN), "servo gains must be finite"),
        (lambda: PhysicsConfig(finger_gain=NAN), "servo gains must be finite"),
        (lambda: PhysicsConfig(finger_centring_gain=NAN), "servo gains must be finite"),
        (lambda: PhysicsConfig(arm_gain=float("inf")), "servo gains must be finite"),
        (lambda: PhysicsConfig(finger_friction=NAN), "finger_friction must be a finite"),
        (lambda: PhysicsConfig(table_friction=-1.0), "table_friction must be a finite"),
        (lambda: PhysicsConfig(gravity=(0.0, 0.0, NAN)), "gravity must be 3 finite"),
        (lambda: PhysicsConfig(frame_mass=NAN), "frame_mass must be finite"),
        (lambda: ObjectConfig(mass=NAN), "size .* and mass must be finite"),
        (lambda: ObjectConfig(size=(NAN, 0.04, 0.04)), "size .* and mass must be finite"),
        (lambda: ObjectConfig(size=(0.04, 0.04, float("inf"))), "size .* and mass must be finite"),
        (lambda: ObjectConfig(friction=NAN), "object friction must be a finite"),
        (lambda: ObjectConfig(yaw_range=NAN), "margin and yaw_range must be finite"),
        (lambda: ObjectConfig(margin=NAN), "margin and yaw_range must be finite"),
        (lambda: SimConfig(home_tcp=(0.6, NAN, 0.3)), "home_tcp must be 3 finite"),
        (lambda: SimConfig(home_yaw=NAN), "home_yaw must be a finite"),
    ],
)
def test_nan_and_infinite_settings_are_refused(make, message: str) -> None:
    with pytest.raises(SimConfigError, match=message):
        make()
