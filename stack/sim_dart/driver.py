"""The simulator behind the driver interface, so the sim and a real arm are interchangeable.

``SimDriver`` is an ``ArmDriver``: connect / activate / ``send`` / ``read_state`` behave as on
hardware (set-points clipped to the joint ranges, commands refused unless active). The methods a
real arm lacks are the simulator's own: ``reset(seed)``, ``step()`` (one control period of
physics), ``render(camera)``, the cameras' models, and ground-truth read-outs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stack.drivers.interface import ArmDriver, JointCommand, JointState, LifecycleError, LifecycleState
from stack.robot.scene import WORKSPACE
from stack.sim_dart.camera import CameraModel, look_at
from stack.sim_dart.config import RGBA, SimConfig
from stack.sim_dart.exceptions import SimConfigError
from stack.sim_dart.randomization import DomainSample, add_noise, sample_domain
from stack.sim_dart.renderer import Renderer
from stack.sim_dart.world import ArmWorld, Contact, SimState, check_seed, finite_vector, object_height

START_INSET = 0.01
"""Distance a start away from home keeps from the workspace box's faces [m]."""
_OFFSET = (
    "start_offset must be 3 finite values (x, y, z) [m] from the object's centre, or None to start from home"
)


def scene_camera(config: SimConfig) -> CameraModel:
    """The nominal fixed scene camera of ``config``."""
    camera = config.scene_camera
    pose = look_at(camera.eye, camera.target, camera.up)
    return CameraModel.from_fov(camera.width, camera.height, camera.fov_y, pose, camera.near, camera.far)


def wrist_camera(config: SimConfig, world_from_camera: NDArray[np.float64]) -> CameraModel:
    """The wrist camera of ``config`` at pose ``world_from_camera`` (4, 4)."""
    camera = config.wrist_camera
    return CameraModel.from_fov(
        camera.width, camera.height, camera.fov_y, world_from_camera, camera.near, camera.far
    )


@dataclass
class SimDriver(ArmDriver):
    """The DART simulator as an arm driver, with a camera renderer.

    A fresh driver holds the arm at its home pose after ``connect()``; ``reset(seed)`` starts an
    episode (arm home, gripper open, object placed from the seed, randomisation drawn from it).
    """

    config: SimConfig = field(default_factory=SimConfig)
    """The simulator's configuration."""
    seed: int = 0
    """Seed of the first episode, and of the seeds drawn when ``reset`` gets none."""
    camera_name: str = "scene"
    """Camera that ``render()`` without a name renders: ``scene`` or ``wrist``; a camera node publishes it."""

    def __post_init__(self) -> None:
        self.seed = check_seed(self.seed, "SimDriver seed")
        self._world: ArmWorld | None = None
        self._renderer: Renderer | None = None
        self._seeds = np.random.default_rng(self.seed)
        self._noise = np.random.default_rng(self.seed)
        self._nominal_scene_camera = self._scene_camera = scene_camera(self.config)
        # The wrist camera's intrinsics, checked once; each frame moves it to the wrist's pose.
        self._wrist_camera = wrist_camera(self.config, np.eye(4))
        self._domain: DomainSample | None = None
        self._nominal_colors: dict[str, RGBA] = {}
        self.episode_seed: int = self.seed
        self._cameras: dict[str, Callable[[], CameraModel]] = {
            "scene": lambda: self._scene_camera,
            "wrist": lambda: self._wrist_camera.moved_to(self.world.wrist_camera_pose()),
        }

    # ArmDriver --------------------------------------------------------------------------------------

    def _connect(self) -> None:
        self._world = ArmWorld(self.config)
        self.reset(self.seed)

    def _disconnect(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._world = None

    def read_state(self) -> JointState:
        """Arm joint positions (6,) [rad], velocities (6,) [rad/s], gripper 0..1, simulated time [s]."""
        positions, velocities, gripper = self.world.arm_state()
        return JointState(positions=positions, velocities=velocities, gripper=gripper, stamp=self.world.time)

    def _write(self, command: JointCommand) -> None:
        self.world.set_targets(np.asarray(command.positions, dtype=float), command.gripper)

    # Simulation -------------------------------------------------------------------------------------

    @property
    def world(self) -> ArmWorld:
        """The DART world (raises unless connected)."""
        if self._world is None:
            raise LifecycleError("the simulator is not connected; call connect() first")
        return self._world

    def reset(self, seed: int | None = None, start_offset: NDArray[np.float64] | None = None) -> SimState:
        """Start an episode from ``seed`` (default: the next seed of the driver's own sequence).

        The arm goes home and holds there, the gripper opens, the object is placed and the
        randomisation is drawn, all from the seed. The lifecycle state does not change.

        Args:
            seed: the episode's seed.
            start_offset: (3,) [m]: start the arm instead with the TCP at the object's centre plus
                this offset (kept inside the workspace box), gripper down; from home where the arm
                cannot reach that point so.

        Raises:
            SimConfigError: for a ``seed`` that is not an integer >= 0, or a ``start_offset`` that is
                not 3 finite values [m]; nothing changes then.
        """
        world = self.world
        if seed is not None:
            seed = check_seed(seed, "reset seed")
        offset = None if start_offset is None else finite_vector(start_offset, 3, _OFFSET)
        self.episode_seed = int(self._seeds.integers(2**31)) if seed is None else seed
        placement, domain, noise = np.random.SeedSequence(self.episode_seed).spawn(3)
        object_xy_yaw = world.sample_object_pose(np.random.default_rng(placement))
        positions = None  # home
        if offset is not None:
            x, y, _ = object_xy_yaw
            centre = (x, y, object_height(self.config.object) / 2.0)  # where reset places it
            low, high = np.add(WORKSPACE.low, START_INSET), np.subtract(WORKSPACE.high, START_INSET)
            positions = world.positions_at(np.clip(np.add(centre, offset), low, high))
        state = world.reset(positions=positions, object_xy_yaw=object_xy_yaw)
        self._noise = np.random.default_rng(noise)
        self._apply_domain(np.random.default_rng(domain))
        return state

    def _apply_domain(self, rng: np.random.Generator) -> None:
        config = self.config
        table = self._visual_nodes("table")
        if not self._nominal_colors:
            for node in (*self._visual_nodes("object"), *table):
                self._nominal_colors[node.getName()] = tuple(node.getVisualAspect().getRGBA())
        table_color = self._nominal_colors[table[0].getName()] if table else (0.5, 0.5, 0.5, 1.0)
        domain = sample_domain(
            config.randomization, rng, config.renderer.light, config.object.color, table_color
        )
        for nodes, color in (
            (self._visual_nodes("object"), domain.object_color),
            (table, domain.table_color),
        ):
            for node in nodes:
                node.getVisualAspect().setRGBA(np.asarray(color or self._nominal_colors[node.getName()]))
        nominal = self._nominal_scene_camera
        self._scene_camera = nominal.with_pose(nominal.world_from_camera @ domain.camera_offset)
        self._domain = domain
        if self._renderer is not None:
            if config.randomization.colors:
                self._renderer.refresh_colors()
            self._renderer.set_light(domain.light)

    def _visual_nodes(self, body_name: str) -> list[Any]:
        world = self.world
        skeleton = world.object if body_name == "object" else world.scene
        body = skeleton.getBodyNode(body_name)
        nodes = (body.getShapeNode(k) for k in range(body.getNumShapeNodes()))
        return [node for node in nodes if node.hasVisualAspect()]

    @property
    def control_period(self) -> float:
        """Simulated time of one :meth:`step` [s] (``PhysicsConfig.stepped_period``)."""
        return self.config.physics.stepped_period

    def step(self) -> None:
        """Physics for one control period (``PhysicsConfig.control_period``); the arm tracks its set-points.

        Allowed while connected in any state: an inactive arm holds its last set-point.
        """
        self.world.step()

    def camera(self, name: str | None = None) -> CameraModel:
        """The model of camera ``name`` as ``render`` uses it now.

        ``name`` is ``scene`` or ``wrist``, by default ``camera_name``. The scene camera includes
        this episode's pose jitter when randomisation is on.
        """
        if name is None:
            name = self.camera_name
        if name not in self._cameras:
            raise SimConfigError(f"unknown camera {name!r}; choose one of {sorted(self._cameras)}")
        return self._cameras[name]()

    @property
    def renderer(self) -> Renderer:
        """The renderer, created at the first use (its GL context costs about 0.1 s)."""
        if self._renderer is None:
            world = self.world
            self._renderer = Renderer([world.arm, world.scene, world.object], self.config.renderer)
            if self._domain is not None:
                self._renderer.set_light(self._domain.light)
        return self._renderer

    def render(self, camera: str | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """An image pair from ``camera`` (default: ``camera_name``): rgb (H, W, 3) uint8, depth (H, W) [m].

        Noise is added when ``RandomizationConfig.noise`` is on, drawn from the episode's seed.
        """
        model = self.camera(camera)
        rgb, depth = self.renderer.render(model)
        return add_noise(rgb, depth, self.config.randomization, self._noise)

    # Ground truth -----------------------------------------------------------------------------------

    def sim_state(self) -> SimState:
        """Every read-out at once (joints, fingers, TCP and object poses, contacts, held).

        (``state`` is the driver's lifecycle state, as on every ``ArmDriver``.)
        """
        return self.world.state()

    def tcp_pose(self) -> NDArray[np.float64]:
        """World pose of the TCP (4, 4)."""
        return self.world.tcp_pose()

    def object_pose(self) -> NDArray[np.float64]:
        """World pose of the object's centre (4, 4)."""
        return self.world.object_pose()

    def contacts(self) -> tuple[Contact, ...]:
        """Contacts of the last physics step."""
        return self.world.contacts()

    def is_held(self) -> bool:
        """Whether the gripper holds the object."""
        return self.world.is_held()

    @property
    def connected(self) -> bool:
        """Whether the simulator runs (any lifecycle state but unconfigured)."""
        return self.state is not LifecycleState.UNCONFIGURED
