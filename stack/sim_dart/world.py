"""The DART world: the arm on its pedestal, the table, and a target object, driven by joint servos.

The arm is driven as a real one is: position set-points q* tracked by DART's SERVO actuators,
whose velocity command Kp (q* - q) is met by the constraint solver with a force no larger than
the URDF's effort limit. ``World.step`` clears the commands, so they are set before every physics
step. (VELOCITY and LOCKED actuators and ``setPositions`` move joints kinematically: they ignore
effort limits and carry nothing, so they are not the control path.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import dartpy as dart
import numpy as np
from numpy.typing import NDArray

from stack.robot.dh import JOINT_LIMITS, JOINT_NAMES
from stack.robot.scene import WORKSPACE
from stack.robot.urdf import ARM_URDF, FINGER_TRAVEL, SCENE_URDF, read_urdf
from stack.sim_dart.config import ObjectConfig, SimConfig, Vec3
from stack.sim_dart.exceptions import SimConfigError, SimError
from stack.sim_dart.reach import TcpIk, down_rotation

FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")
FINGER_BODIES = ("finger_left", "finger_right")
SUPPORT_BODIES = ("table", "floor")
"""Bodies an object rests on when it is not held."""
MAX_PLACEMENT_DRAWS = 100
UNLIMITED_VELOCITY = 1e3
"""Velocity limit given to DART's joints [rad/s or m/s]; the servo commands keep the URDF's."""

COLLISION_DETECTORS: dict[str, Callable[[], dart.collision.CollisionDetector]] = {
    "ode": dart.collision.OdeCollisionDetector,
    "bullet": dart.collision.BulletCollisionDetector,
    "dart": dart.collision.DARTCollisionDetector,
    "fcl": dart.collision.FCLCollisionDetector,
}
"""Collision detector name -> factory. ODE handles box-box contacts and cylinders well."""


def _box(size: Vec3) -> dart.dynamics.Shape:
    return dart.dynamics.BoxShape(np.asarray(size, dtype=float))


def _cylinder(size: Vec3) -> dart.dynamics.Shape:
    return dart.dynamics.CylinderShape(size[0] / 2.0, size[2])


def _sphere(size: Vec3) -> dart.dynamics.Shape:
    return dart.dynamics.SphereShape(size[0] / 2.0)


OBJECT_SHAPES: dict[str, Callable[[Vec3], dart.dynamics.Shape]] = {
    "box": _box,
    "cylinder": _cylinder,
    "sphere": _sphere,
}
"""Object shape name -> DART shape of ``ObjectConfig.size``."""


def object_height(config: ObjectConfig) -> float:
    """Height of the object standing on the table [m]."""
    return config.size[0] if config.shape == "sphere" else config.size[2]


def world_transform(frame: dart.dynamics.Frame) -> NDArray[np.float64]:
    """World pose (4, 4) of a DART frame (a body node, a shape node).

    ``getTransform()`` returns the world transform as ``getWorldTransform()`` does, in less than
    half the time through dartpy's bindings (about 2 µs against 4-6 µs).
    """
    return np.asarray(frame.getTransform().matrix())


def finite_vector(values: object, size: int, what: str) -> NDArray[np.float64]:
    """``values`` as ``size`` finite floats, or a SimConfigError that begins with ``what``."""
    try:
        vector = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        vector = np.full(0, np.nan)
    if vector.shape != (size,) or not np.all(np.isfinite(vector)):
        raise SimConfigError(f"{what}, got {values!r}")
    return vector


def check_joint_positions(positions: object, name: str) -> NDArray[np.float64]:
    """``positions`` as 6 finite arm joint angles [rad] inside the D-H joint ranges, or a SimConfigError.

    The error names the first joint out of its range, its value and the range: the servos would
    otherwise start against a limit (DART's limit constraint throws such a joint back at speed).
    """
    q = finite_vector(positions, 6, f"{name} must be 6 finite joint angles [rad]")
    outside = np.flatnonzero(np.abs(q) > JOINT_LIMITS)
    if outside.size:
        k = int(outside[0])
        raise SimConfigError(
            f"{name}: {JOINT_NAMES[k]} = {q[k]:.4g} rad is outside its range "
            f"[{-JOINT_LIMITS[k]:.4g}, {JOINT_LIMITS[k]:.4g}] rad; pass angles inside the D-H joint "
            "ranges (stack.robot.dh.JOINT_LIMITS)"
        )
    return q


def check_seed(seed: object, name: str = "seed") -> int:
    """``seed`` as an int >= 0 (numpy's generators refuse negative ones), or a SimConfigError."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SimConfigError(f"{name} must be an integer >= 0, got {seed!r}; pass a non-negative int")
    return int(seed)


def _index(dofs: list[int]) -> slice | list[int]:
    """An index of the entries ``dofs`` of a skeleton's vector: a slice when they are consecutive."""
    if dofs == list(range(dofs[0], dofs[0] + len(dofs))):
        return slice(dofs[0], dofs[0] + len(dofs))
    return dofs


@dataclass(frozen=True)
class Contact:
    """One contact point of the last physics step."""

    body_a: str
    """Name of the first body."""
    body_b: str
    """Name of the second body."""
    point: NDArray[np.float64]
    """Contact point in the world (3,) [m]."""
    normal: NDArray[np.float64]
    """Contact normal in the world (3,)."""
    depth: float
    """Penetration depth [m]."""

    def involves(self, a: str, b: str | None = None) -> bool:
        """Whether the contact is between bodies ``a`` and ``b`` (or ``a`` and anything)."""
        pair = (self.body_a, self.body_b)
        return a in pair and (b is None or b in pair)


@dataclass(frozen=True, eq=False)
class SimState:
    """Everything the simulator reports at one instant."""

    time: float
    """Simulated time since the world was built [s]."""
    positions: NDArray[np.float64]
    """Arm joint positions (6,) [rad]."""
    velocities: NDArray[np.float64]
    """Arm joint velocities (6,) [rad/s]."""
    fingers: NDArray[np.float64]
    """Finger openings (2,) [m], 0 closed .. FINGER_TRAVEL open."""
    gripper: float
    """Gripper opening 0 closed .. 1 open (mean of the fingers)."""
    tcp_pose: NDArray[np.float64]
    """World pose of the tool centre point (4, 4)."""
    object_pose: NDArray[np.float64]
    """World pose of the object's centre (4, 4)."""
    contacts: tuple[Contact, ...]
    """Contacts of the last physics step."""
    held: bool
    """Whether the gripper holds the object (both fingers touch it, nothing under it does)."""


def load_skeleton(path: str, fixed_root: bool, frame_mass: float) -> dart.dynamics.Skeleton:
    """A skeleton from a URDF file, checked for a welded root when ``fixed_root``.

    Raises:
        RobotModelError: when the file is missing or malformed.
        SimError: when the root joint is not fixed although it must be.
    """
    read_urdf(path)
    loader = dart.utils.DartLoader()
    options = loader.getOptions()
    options.mDefaultRootJointType = dart.utils.DartLoaderRootJointType.FIXED
    # Links without <inertial> (pure frames) get this instead of DART's default 1 kg.
    options.mDefaultInertia = dart.dynamics.Inertia(frame_mass, np.zeros(3), frame_mass * 1e-4 * np.eye(3))
    loader.setOptions(options)
    skeleton = loader.parseSkeleton(str(path))
    if skeleton is None:
        raise SimError(f"DART could not load {path}; check it with `python -m stack.robot.urdf --check`")
    if fixed_root and skeleton.getRootJoint().getType() != "WeldJoint":
        raise SimError(
            f"{path}: the root joint is a {skeleton.getRootJoint().getType()}, but the arm must be fixed "
            "to the world; give the URDF a `world` link with a fixed joint to the base"
        )
    return skeleton


class ArmWorld:
    """The simulated cell: arm, scene and object in one DART world."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        physics = self.config.physics
        if physics.collision_detector not in COLLISION_DETECTORS:
            raise SimConfigError(
                f"unknown collision detector {physics.collision_detector!r}; "
                f"choose one of {sorted(COLLISION_DETECTORS)}"
            )
        if self.config.object.shape not in OBJECT_SHAPES:
            raise SimConfigError(
                f"unknown object shape {self.config.object.shape!r}; choose one of {sorted(OBJECT_SHAPES)}"
            )
        self.arm = load_skeleton(str(ARM_URDF), fixed_root=True, frame_mass=physics.frame_mass)
        self.scene = load_skeleton(str(SCENE_URDF), fixed_root=True, frame_mass=physics.frame_mass)
        self.object = self._make_object(self.config.object)
        self.world = dart.simulation.World()
        self.world.setTimeStep(physics.time_step)
        self.world.setGravity(np.asarray(physics.gravity, dtype=float))
        self.world.getConstraintSolver().setCollisionDetector(
            COLLISION_DETECTORS[physics.collision_detector]()
        )
        self._shape_bodies: dict[str, str] = {}
        self._prepare_collisions(self.arm, physics.collide_bodies, physics.finger_friction)
        self._prepare_collisions(self.scene, physics.scene_collide_bodies, physics.table_friction)
        self._prepare_collisions(self.object, ("object",), self.config.object.friction)
        for skeleton in (self.arm, self.scene, self.object):
            self.world.addSkeleton(skeleton)

        self.arm_joints = [self.arm.getJoint(name) for name in JOINT_NAMES]
        self.finger_joints = [self.arm.getJoint(name) for name in FINGER_JOINTS]
        self._arm_dofs = [j.getIndexInSkeleton(0) for j in self.arm_joints]
        self._finger_dofs = [j.getIndexInSkeleton(0) for j in self.finger_joints]
        self._arm_index = _index(self._arm_dofs)
        self._finger_index = _index(self._finger_dofs)
        for joint in (*self.arm_joints, *self.finger_joints):
            joint.setActuatorType(dart.dynamics.ActuatorType.SERVO)
            joint.setLimitEnforcement(True)
        dofs = self.arm.getNumDofs()
        self._gain = np.zeros(dofs)
        self._gain[self._arm_dofs] = physics.arm_gain
        self._gain[self._finger_dofs] = physics.finger_gain
        # The URDF's speed limits bound the servo commands. DART's own velocity limits are lifted:
        # once a joint touches one, DART's velocity-limit constraint replaces the servo and the joint
        # coasts at the limit, deaf to its commands.
        self._velocity_limit = np.asarray(self.arm.getVelocityUpperLimits(), dtype=float)
        self.arm.setVelocityUpperLimits(np.full(dofs, UNLIMITED_VELOCITY))
        self.arm.setVelocityLowerLimits(np.full(dofs, -UNLIMITED_VELOCITY))
        self._targets = np.zeros(dofs)
        # Buffers of the servo loop, which runs every physics step.
        self._lower_velocity = -self._velocity_limit
        self._commands = np.zeros(dofs)

        self.tcp = self.arm.getBodyNode("tcp")
        self.flange = self.arm.getBodyNode("flange")
        self.wrist_camera = self.arm.getBodyNode("wrist_camera")
        self.object_body = self.object.getBodyNode(0)
        self._ik: TcpIk | None = None
        self.home_positions = self._home_positions()
        self._placement_seeds = np.random.default_rng(0)
        self.placement_seed = 0
        """Seed of the last drawn object placement (``reset``'s, or the next of the world's own sequence)."""
        self.reset(seed=0)

    # Construction -----------------------------------------------------------------------------------

    @staticmethod
    def _make_object(config: ObjectConfig) -> dart.dynamics.Skeleton:
        """A free-floating skeleton holding one shape with visual, collision and dynamics aspects."""
        skeleton = dart.dynamics.Skeleton("object")
        _, body = skeleton.createFreeJointAndBodyNodePair()
        body.setName("object")
        shape = OBJECT_SHAPES[config.shape](config.size)
        node = body.createShapeNode(shape)
        node.setName("object_shape")
        node.createVisualAspect().setRGBA(np.asarray(config.color, dtype=float))
        node.createCollisionAspect()
        node.createDynamicsAspect()
        body.setInertia(dart.dynamics.Inertia(config.mass, np.zeros(3), shape.computeInertia(config.mass)))
        return skeleton

    def _prepare_collisions(
        self, skeleton: dart.dynamics.Skeleton, keep: tuple[str, ...], friction: float
    ) -> None:
        """Keep collision shapes only on ``keep`` bodies (the rest costs time and touches nothing)."""
        for body in skeleton.getBodyNodes():
            for k in range(body.getNumShapeNodes()):
                node = body.getShapeNode(k)
                if not node.hasCollisionAspect():
                    continue
                if body.getName() not in keep:
                    node.removeCollisionAspect()
                    continue
                self._shape_bodies[node.getName()] = body.getName()
                node.getDynamicsAspect().setFrictionCoeff(friction)

    def _home_positions(self) -> NDArray[np.float64]:
        if self.config.home_positions is not None:
            return check_joint_positions(self.config.home_positions, "home_positions")
        self._ik = ik = TcpIk()
        solution = ik.solve(
            np.asarray(self.config.home_tcp, dtype=float), down_rotation(self.config.home_yaw)
        )
        if not solution.converged:
            raise SimConfigError(
                f"home_tcp {self.config.home_tcp} is out of the arm's reach with the gripper down "
                f"(residual {solution.error:.3g} m); choose a point inside the workspace box"
            )
        return solution.positions

    # Episode ----------------------------------------------------------------------------------------

    def sample_object_pose(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A random object placement ``(x [m], y [m], yaw [rad])`` on the table inside the workspace box.

        With ``ObjectConfig.reachable_only``, placements the gripper cannot reach pointing down are
        drawn again (at most ``MAX_PLACEMENT_DRAWS`` times).

        Raises:
            SimConfigError: when no reachable placement turns up (a margin too large, a base moved away).
        """
        config = self.config.object
        low = np.array(WORKSPACE.low[:2]) + config.margin
        high = np.array(WORKSPACE.high[:2]) - config.margin
        if np.any(low >= high):
            raise SimConfigError(f"object margin {config.margin} m leaves no room inside the workspace box")
        for _ in range(MAX_PLACEMENT_DRAWS):
            x, y = rng.uniform(low, high)
            yaw = rng.uniform(-config.yaw_range, config.yaw_range) if config.yaw_range > 0 else 0.0
            if not config.reachable_only or self.reachable(
                np.array([x, y, object_height(config) / 2.0]), yaw
            ):
                return float(x), float(y), float(yaw)
        raise SimConfigError(
            f"no reachable object placement in {MAX_PLACEMENT_DRAWS} draws; "
            "reduce ObjectConfig.margin or set reachable_only=False"
        )

    def reachable(self, position: NDArray[np.float64], yaw: float = 0.0) -> bool:
        """Whether the TCP reaches ``position`` (3,) [m] with the gripper pointing down at ``yaw`` [rad]."""
        return self.positions_at(position, yaw) is not None

    def positions_at(
        self, position: NDArray[np.float64], yaw: float | None = None
    ) -> NDArray[np.float64] | None:
        """Arm joint positions (6,) [rad] that put the TCP at ``position`` (3,) [m], gripper down.

        The gripper's yaw is ``yaw`` [rad] (default: the home pose's), the solve starts from home;
        None where the arm cannot reach ``position`` so.
        """
        if self._ik is None:
            self._ik = TcpIk()
        rotation = down_rotation(self.config.home_yaw if yaw is None else yaw)
        solution = self._ik.solve(position, rotation, self.home_positions)
        return solution.positions if solution.converged else None

    def reset(
        self,
        seed: int | None = None,
        positions: NDArray[np.float64] | None = None,
        gripper: float = 1.0,
        object_xy_yaw: tuple[float, float, float] | None = None,
    ) -> SimState:
        """Start over: arm, gripper and object placed, velocities zero, time 0.

        The arm goes to ``positions`` (6,) [rad] (default: home) and holds there, the gripper to
        ``gripper`` (0 closed .. 1 open, default open), and the object to ``object_xy_yaw``
        (x [m], y [m], yaw [rad]) or to a placement drawn from ``seed``.

        Without ``seed`` (and without ``object_xy_yaw``) the seed is the next of the world's own
        sequence, ``np.random.default_rng(0)`` at construction, advanced by each such reset: a new
        world's unseeded resets repeat run to run, as ``SimDriver.reset()``'s do. The seed used is
        ``placement_seed``; ``reset(seed=world.placement_seed)`` repeats the placement.

        Raises:
            SimConfigError: for ``positions`` that are not 6 finite angles inside the joint ranges, or
                a ``seed`` that is not an integer >= 0.
        """
        q = self.home_positions if positions is None else check_joint_positions(positions, "reset positions")
        if object_xy_yaw is not None:
            placement = object_xy_yaw
        else:
            seed = int(self._placement_seeds.integers(2**31)) if seed is None else check_seed(seed)
            self.placement_seed = seed
            placement = self.sample_object_pose(np.random.default_rng(seed))
        self.world.reset()
        full = np.zeros(self.arm.getNumDofs())
        full[self._arm_dofs] = q
        full[self._finger_dofs] = np.clip(gripper, 0.0, 1.0) * FINGER_TRAVEL
        self.arm.setPositions(full)
        self.arm.setVelocities(np.zeros_like(full))
        self._targets = full.copy()
        self.place_object(*placement)
        self.world.getConstraintSolver().clearLastCollisionResult()
        return self.state()

    def place_object(self, x: float, y: float, yaw: float = 0.0) -> None:
        """Set the object at rest on the table at ``(x, y)`` [m] with ``yaw`` [rad]."""
        pose = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        pose[:3, 3] = (x, y, object_height(self.config.object) / 2.0)
        joint = self.object.getRootJoint()
        joint.setPositions(dart.dynamics.FreeJoint.convertToPositions(dart.math.Isometry3(pose)))
        joint.setVelocities(np.zeros(6))

    # Control ----------------------------------------------------------------------------------------

    def set_targets(self, positions: NDArray[np.float64], gripper: float) -> None:
        """Servo set-points: arm joints ``positions`` (6,) [rad] and the gripper opening 0 closed .. 1 open.

        The caller clips to the joint ranges (``ArmDriver.send`` does); the servos keep the limits.
        """
        self._targets[self._arm_index] = positions
        self._targets[self._finger_index] = min(max(float(gripper), 0.0), 1.0) * FINGER_TRAVEL

    def physics_step(self) -> None:
        """One physics step: servo commands from the set-points, then DART's step (which clears them)."""
        self.step(1)

    def step(self, steps: int | None = None) -> None:
        """Physics for one control period (or ``steps`` physics steps).

        Before every physics step the servo commands are set from the set-points: the velocity
        ``Kp (q* - q)``, clipped to the URDF's speed limits.
        """
        # The loop body runs once per physics step (250 times per simulated second): its names are
        # bound once, and the commands are computed in place into one buffer.
        get_positions, set_commands, world_step = self.arm.getPositions, self.arm.setCommands, self.world.step
        gain, targets, commands = self._gain, self._targets, self._commands
        low, high = self._lower_velocity, self._velocity_limit
        left, right = self._finger_dofs
        left_limit, right_limit = high.item(left), high.item(right)
        centring_gain = self.config.physics.finger_centring_gain
        subtract, multiply, maximum, minimum = np.subtract, np.multiply, np.maximum, np.minimum
        for _ in range(self.config.physics.steps_per_control if steps is None else steps):
            q = get_positions()
            multiply(gain, subtract(targets, q, out=commands), out=commands)
            minimum(maximum(commands, low, out=commands), high, out=commands)
            # The fingers move as if linked, like a one-motor gripper: a term on their difference
            # keeps them symmetric while both squeeze (added after the clip, and clipped again, so
            # a saturated squeeze still centres them). Two numbers: plain floats are quicker.
            centring = centring_gain * (q.item(left) - q.item(right)) / 2.0
            commands[left] = min(max(commands.item(left) - centring, -left_limit), left_limit)
            commands[right] = min(max(commands.item(right) + centring, -right_limit), right_limit)
            set_commands(commands)
            world_step()

    # Read-outs --------------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return float(self.world.getTime())

    def joint_positions(self) -> NDArray[np.float64]:
        """Arm joint positions (6,) [rad]."""
        return self.arm.getPositions()[self._arm_index]

    def joint_velocities(self) -> NDArray[np.float64]:
        """Arm joint velocities (6,) [rad/s]."""
        return self.arm.getVelocities()[self._arm_index]

    def finger_positions(self) -> NDArray[np.float64]:
        """Finger openings (2,) [m]."""
        return self.arm.getPositions()[self._finger_index]

    def gripper_opening(self) -> float:
        """Gripper opening 0 closed .. 1 open (the mean of the fingers' openings)."""
        return self._opening(self.arm.getPositions())

    def _opening(self, q: NDArray[np.float64]) -> float:
        left, right = self._finger_dofs
        return (q.item(left) + q.item(right)) / 2.0 / FINGER_TRAVEL

    def arm_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Arm joint positions (6,) [rad], velocities (6,) [rad/s] and the gripper opening 0 .. 1, at once."""
        q = self.arm.getPositions()
        return q[self._arm_index], self.arm.getVelocities()[self._arm_index], self._opening(q)

    def tcp_pose(self) -> NDArray[np.float64]:
        """World pose of the TCP (4, 4)."""
        return world_transform(self.tcp)

    def flange_pose(self) -> NDArray[np.float64]:
        """World pose of the flange (4, 4)."""
        return world_transform(self.flange)

    def wrist_camera_pose(self) -> NDArray[np.float64]:
        """World pose of the wrist camera frame (4, 4); it looks along its z axis."""
        return world_transform(self.wrist_camera)

    def object_pose(self) -> NDArray[np.float64]:
        """World pose of the object's centre (4, 4)."""
        return world_transform(self.object_body)

    def contacts(self) -> tuple[Contact, ...]:
        """Contacts found in the last physics step."""
        result = self.world.getLastCollisionResult()
        names = self._shape_bodies
        return tuple(
            Contact(
                body_a=names.get(c.collisionObject1.getShapeFrame().getName(), "?"),
                body_b=names.get(c.collisionObject2.getShapeFrame().getName(), "?"),
                point=np.array(c.point),
                normal=np.array(c.normal),
                depth=float(c.penetrationDepth),
            )
            for c in result.getContacts()
        )

    def is_held(self, contacts: tuple[Contact, ...] | None = None) -> bool:
        """Whether both fingers touch the object and neither the table nor the floor does."""
        contacts = self.contacts() if contacts is None else contacts
        touching = {c.body_b if c.body_a == "object" else c.body_a for c in contacts if c.involves("object")}
        return all(f in touching for f in FINGER_BODIES) and not touching.intersection(SUPPORT_BODIES)

    def state(self) -> SimState:
        """A snapshot of every read-out."""
        contacts = self.contacts()
        return SimState(
            time=self.time,
            positions=self.joint_positions(),
            velocities=self.joint_velocities(),
            fingers=self.finger_positions(),
            gripper=self.gripper_opening(),
            tcp_pose=self.tcp_pose(),
            object_pose=self.object_pose(),
            contacts=contacts,
            held=self.is_held(contacts),
        )
