"""The task environment: camera -> perception -> observation; action -> QP IK -> joint set-points -> physics.

``ArmGraspEnv`` (registered as ``stack/ArmGrasp-v0`` when ``stack`` is imported) is the one place
the task is defined. One step:

1. the action ``a`` in [-1, 1]^3 (clipped; NaN, infinity or a wrong shape are refused) becomes the
   Cartesian TCP step ``dx = a * max_step_m`` [m, world frame];
2. the QP IK turns it into a joint step ``dq`` from the measured joints ``q``, keeping the gripper
   pointing down and the TCP target inside the workspace box;
3. the arm's servos get the set-point ``q + dq`` and the physics runs for one control period;
4. the wrist camera's frame (or the scene camera's) becomes the (4, 84, 84) uint8 observation.

The episode ends when the TCP comes within ``REACH_DISTANCE`` (1 cm) of the object's centre (the
grasp then runs inside that step: close, lift, hold), when the TCP leaves the workspace box, or
when ``max_steps`` steps have run (truncated). Both failures pay the paper's penalty.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from stack.drivers.interface import JointCommand
from stack.ik_qp import IkConfig, IkSolver, make_backend
from stack.perception import PROCESSORS, CameraModel, PerceptionConfig, make_processor
from stack.policy.exceptions import InvalidConfig, PolicyError
from stack.policy.rewards import REACH_DISTANCE, REWARDS, StepOutcome, make_reward
from stack.robot.scene import WORKSPACE
from stack.sim_dart.config import PhysicsConfig, SimConfig
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.randomization import add_noise
from stack.sim_dart.world import FINGER_BODIES

ACTION_DIM = 3
"""Action: the TCP step along world x, y, z, each in [-1, 1]."""
CAMERAS = ("scene", "wrist")
"""Cameras the observation can come from."""
START_NEAR_DISTANCE = (0.06, 0.14)
"""Range of a near start's TCP-to-object distance [m]: outside the 5 cm tier, inside the 20 cm one."""
START_NEAR_ELEVATION = (math.pi / 4, math.pi / 2)
"""Range of a near start's elevation above the object's centre [rad]: from above, as the gripper
points down."""
RENDER_MODES = ("rgb_array",)
"""``render_mode`` values the environment supports."""


class InvalidAction(PolicyError, ValueError):
    """An action of the wrong shape or with NaN or infinity; the environment's state is unchanged."""


class EpisodeError(PolicyError, RuntimeError):
    """``step`` before ``reset`` or after the episode ended."""


@dataclass(frozen=True)
class GraspConfig:
    """The grasp that runs inside the step that reaches the target."""

    close_time: float = 0.6
    """Longest time the gripper closes before the lift starts [s]; it stops early once both fingers
    touch the object."""
    squeeze_time: float = 0.2
    """Time the closed gripper squeezes after both fingers touch, before lifting [s]."""
    lift_height: float = 0.10
    """Height the TCP rises after closing [m]."""
    lift_time: float = 1.0
    """Time of the lift [s]; the TCP's target rises linearly over it."""
    hold_time: float = 1.0
    """Time the lifted object is held before success is judged [s]."""
    success_lift: float = 0.05
    """Least rise of the object's centre for a success [m]; the object must also be held."""

    def __post_init__(self) -> None:
        for name in ("close_time", "squeeze_time", "lift_height", "lift_time", "hold_time", "success_lift"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise InvalidConfig(f"GraspConfig.{name} = {getattr(self, name)!r} must be finite and >= 0")
        if self.success_lift > self.lift_height:
            raise InvalidConfig(
                f"GraspConfig.success_lift ({self.success_lift} m) exceeds lift_height "
                f"({self.lift_height} m), so no grasp could succeed; lower success_lift or raise lift_height"
            )


HOME_TCP = (0.6, 0.0, 0.2)
"""TCP position at reset [m]: above the workspace box's centre, 0.18 m above a cube's centre. The
wrist camera sees the table area from there, all but one corner behind a finger (about 1 % of the
cube's placements, near x = 0.85, y = -0.25 m, start unseen), and random moves from it enter the
outermost reward tier (dis <= 0.2 m) in about a quarter of the episodes; from 0.3 m, in one in twenty."""


DEPTH_RANGES: dict[str, tuple[float, float]] = {"wrist": (0.0, 0.5), "scene": (1.0, 2.2)}
"""z-depths [m] the depth channel spans (0..255), per camera, when ``EnvConfig.perception`` is None.
The wrist camera sees the table from 0.05 to about 0.45 m (2 mm a level) while the TCP stays below
about 0.4 m (the workspace box reaches 0.6 m; above 0.4 m the table lies beyond the range and reads
255, as far as it does no target); the scene
camera sees the arm and the workspace box between about 1.2 and 2.0 m, so a 4 cm cube stands about
8 levels above the table."""


TIME_STEP = 0.006
"""The task's physics step [s], 8 per control period: two thirds of the physics time of 4 ms steps,
with grasps as good. On the 150 held-out episodes (``python bench/time_step.py --seeds 0 1 2``) the
scripted baseline grasps 150/150 at 4 and 6 ms and 147/150 at 8 ms, the shipped policy (trained at
4 ms) 147, 150 and 147; the fingers press 1.1, 1.7 and 2.2 mm into the cube (median)."""


def _default_sim() -> SimConfig:
    # A 20 Hz policy rate: the servos (gain 12/s) cover about 45 % of each set-point step within a period.
    return SimConfig(physics=PhysicsConfig(time_step=TIME_STEP, control_period=0.05), home_tcp=HOME_TCP)


@dataclass(frozen=True)
class EnvConfig:
    """The task: rewards, observation, action scale, episode limits and the parts' own settings."""

    reward_mode: str = "hierarchical"
    """Reward mode, a key of ``stack.policy.rewards.REWARDS``: ``hierarchical`` (the paper's tiers paid
    every step), ``hierarchical_once`` (each tier once per episode), ``sparse`` or ``dense``."""
    obs_mode: str = "rgbd"
    """Observation processor (``stack.perception.PROCESSORS``): ``rgbd`` or ``gray4``; replaces
    ``perception.mode``."""
    max_steps: int = 50
    """Steps per episode before it is truncated with the step-limit penalty. The longest straight
    path from home to a target (about 0.5 m) takes about 25 steps at full speed."""
    max_step_m: float = 0.04
    """Cartesian set-point step per unit of action along each axis [m]. The servos cover about 45 % of
    a set-point step within one control period, so full speed is about 1.8 cm per step (0.36 m/s)."""
    workspace_tolerance: float = 0.005
    """Distance the TCP may be outside the workspace box before the episode ends out of bounds [m].
    The IK keeps the TCP's target inside the box (``IkConfig.workspace``), so with the default IK the
    TCP leaves it only by tracking overshoot; ``ik=replace(EnvConfig().ik, workspace=None)`` lets a
    policy leave it."""
    camera: str = "wrist"
    """Camera of the observation: ``wrist`` (on the gripper, looking down past the fingers) or
    ``scene`` (fixed beside the table). From the wrist a 4 cm cube spans 5 px at home and grows as the
    gripper nears it; from the scene camera it spans 3-4 px wherever it is. The policy's CNN fitted to
    the TCP-to-target vector (``bench/observation.py``, same data size and time) errs by a median
    2.2 cm from the wrist's frames and 4.9 cm from the scene camera's, and the task asks for 1 cm."""
    render_size: int = 256
    """Side of the frame ``render()`` returns in ``rgb_array`` mode [px]."""
    sim: SimConfig = field(default_factory=_default_sim)
    """The simulator: physics (one control period per step: 8 steps of ``TIME_STEP``), object placement
    (``object.margin`` from the box's sides), cameras, randomisation, home pose (``home_tcp``,
    ``HOME_TCP`` by default, gripper down)."""
    ik: IkConfig = field(default_factory=lambda: IkConfig(backend="daqp"))
    """The IK; the env solves with :attr:`task_ik`, this with its ``dt`` and ``max_step`` set by the
    task, and so does the IK node that ``stack.policy.launch`` starts. Solved by DAQP (exact, and with no
    problem to set up at each reset): a step 5 % cheaper than with the persistent OSQP problem, the
    joints within 1e-9 rad of OSQP's over 1000 random-action steps, the same outcomes, and the
    shipped policy and the scripted baseline 50/50 on each held-out set either way."""
    perception: PerceptionConfig | None = None
    """Frames to observations; ``mode`` is replaced by ``obs_mode``. None: the defaults with the
    camera's depth range, ``DEPTH_RANGES[camera]``."""
    grasp: GraspConfig = field(default_factory=GraspConfig)
    """The grasp after the target is reached."""
    start_near_probability: float = 0.0
    """Chance that an episode starts with the TCP near the object (:data:`START_NEAR_DISTANCE` from
    its centre, from above) instead of at home: a start-state curriculum for training, which sets it
    per epoch through ``reset(options={"start_near_probability": p})``. 0: every episode from home."""

    def __post_init__(self) -> None:
        if self.reward_mode not in REWARDS:
            raise InvalidConfig(f"unknown reward_mode {self.reward_mode!r}; choose one of {sorted(REWARDS)}")
        if self.obs_mode not in PROCESSORS:
            raise InvalidConfig(f"unknown obs_mode {self.obs_mode!r}; choose one of {sorted(PROCESSORS)}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise InvalidConfig(f"max_steps must be a positive int, got {self.max_steps!r}")
        if not (math.isfinite(self.max_step_m) and 0.0 < self.max_step_m <= 0.2):
            raise InvalidConfig(f"max_step_m must lie in (0, 0.2] m, got {self.max_step_m!r}")
        if not (math.isfinite(self.workspace_tolerance) and self.workspace_tolerance >= 0.0):
            raise InvalidConfig(f"workspace_tolerance must be >= 0 [m], got {self.workspace_tolerance!r}")
        _probability(self.start_near_probability)
        if self.camera not in CAMERAS:
            raise InvalidConfig(f"unknown camera {self.camera!r}; choose one of {list(CAMERAS)}")
        if not (isinstance(self.render_size, int) and self.render_size >= 1):
            raise InvalidConfig(f"render_size must be a positive int [px], got {self.render_size!r}")

    @property
    def observation_perception(self) -> PerceptionConfig:
        """The perception settings that make the observation: ``perception``, or the camera's defaults."""
        perception = self.perception or PerceptionConfig(depth_range=DEPTH_RANGES[self.camera])
        return dataclasses.replace(perception, mode=self.obs_mode)

    @property
    def control_period(self) -> float:
        """Simulated time of one step [s]."""
        return self.sim.physics.stepped_period

    @property
    def task_ik(self) -> IkConfig:
        """``ik`` with the control period as ``dt`` and the longest action step as ``max_step``.

        The longest step is ``sqrt(3) * max_step_m``, so the IK never shortens an action.
        """
        return dataclasses.replace(self.ik, dt=self.control_period, max_step=math.sqrt(3.0) * self.max_step_m)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One rendered frame with the camera model that images it."""

    rgb: NDArray[np.uint8]
    """Colour (H, W, 3) uint8, top row first."""
    depth: NDArray[np.float32]
    """z-depth (H, W) float32 [m]; the camera's far clip where nothing is seen."""
    camera: CameraModel
    """Pinhole model (OpenCV axes) of this frame, pose included, for ``stack.perception``."""


@dataclass(frozen=True)
class GraspResult:
    """What the grasp after a reach achieved."""

    lift: float
    """Rise of the object's centre from before the grasp to the end of the hold [m]."""
    held: bool
    """Whether both fingers hold the object and nothing under it touches it, at the end of the hold."""
    success: bool
    """``lift >= success_lift and held``."""


def check_action(action: object) -> NDArray[np.float64]:
    """``action`` as a finite (3,) float array clipped to [-1, 1].

    Raises:
        InvalidAction: for something that is not 3 finite numbers.
    """
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InvalidAction(
            f"the action must be {ACTION_DIM} numbers (TCP step along x, y, z in [-1, 1]), got {action!r}"
        ) from error
    if a.shape != (ACTION_DIM,):
        raise InvalidAction(
            f"the action must have shape ({ACTION_DIM},) (TCP step along x, y, z in [-1, 1]), got shape "
            f"{a.shape}; a vector env's single env takes one row of the batch"
        )
    # Plain floats: three numbers are checked faster one by one than as an array.
    if not all(map(math.isfinite, a.tolist())):
        raise InvalidAction(f"the action {a.tolist()} holds NaN or infinity; pass finite values in [-1, 1]")
    return np.minimum(np.maximum(a, -1.0), 1.0)


def _probability(value: object) -> float:
    """``value`` as a probability; raises InvalidConfig naming it when it is not one."""
    try:
        p = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        p = math.nan
    if not 0.0 <= p <= 1.0:
        raise InvalidConfig(f"start_near_probability must be a number in [0, 1], got {value!r}")
    return p


def _start_offset(rng: np.random.Generator, probability: float) -> NDArray[np.float64] | None:
    """A near start's TCP offset from the object's centre (3,) [m] with chance ``probability``, else None.

    The draws come first whatever the outcome, so an episode is the same function of its seed at
    every probability but for where it starts.
    """
    chance, distance, elevation, azimuth = rng.random(4)
    if chance >= probability:
        return None
    d = START_NEAR_DISTANCE[0] + distance * (START_NEAR_DISTANCE[1] - START_NEAR_DISTANCE[0])
    up = START_NEAR_ELEVATION[0] + elevation * (START_NEAR_ELEVATION[1] - START_NEAR_ELEVATION[0])
    around = 2.0 * math.pi * azimuth
    return d * np.array([math.cos(up) * math.cos(around), math.cos(up) * math.sin(around), math.sin(up)])


def perception_camera(camera: Any) -> CameraModel:
    """The simulator's pinhole model (``stack.sim_dart.camera.CameraModel``) as perception's."""
    return CameraModel(
        camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy, camera.world_from_camera
    )


class ArmGraspEnv(gym.Env[NDArray[np.uint8], NDArray[np.float32]]):
    """Reach the cube from pixels, then grasp it: the paper's task on the DART arm.

    Args:
        config: the task; the keyword arguments below replace its fields.
        reward_mode: replaces ``config.reward_mode``.
        obs_mode: replaces ``config.obs_mode``.
        render_mode: None or ``rgb_array`` (``render()`` returns the scene camera at ``render_size``).

    Spaces: observations (4, 84, 84) uint8 (``rgbd``: R, G, B, depth; ``gray4``: four gray frames,
    oldest first); actions Box(-1, 1, (3,)) float32.

    ``info`` after reset and every step: ``dis`` (TCP-to-object distance [m]), ``is_success`` (the
    grasp lifted the object by ``success_lift`` and holds it), ``steps`` (steps used this episode),
    ``outcome`` (``running``, ``reached``, ``out_of_bounds`` or ``step_limit``), ``tcp_position``
    ((3,) [m], the arm's forward kinematics of its measured joints, as a real arm reports it).
    ``dis`` and ``tcp_position`` are those the reward was computed from: on the reaching step,
    before the grasp. Reaching (the grasp then runs within the step) and leaving the box end the
    episode (``terminated``); the step limit truncates it; both failures pay the penalty.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 20}  # noqa: RUF012 (gymnasium's type)

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        reward_mode: str | None = None,
        obs_mode: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        config = config if config is not None else EnvConfig()
        if reward_mode is not None:
            config = dataclasses.replace(config, reward_mode=reward_mode)
        if obs_mode is not None:
            config = dataclasses.replace(config, obs_mode=obs_mode)
        self.config = config
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise InvalidConfig(
                f"unknown render_mode {render_mode!r}; choose None or one of {list(RENDER_MODES)}"
            )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.config.control_period)}
        self.reward = make_reward(self.config.reward_mode)
        self.processor = make_processor(self.config.observation_perception)
        self.observation_space = gym.spaces.Box(0, 255, self.processor.observation_shape, np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.ik = IkSolver(self.config.task_ik)
        self.sim = SimDriver(config=self.config.sim, camera_name=self.config.camera)
        self._start_near = self.config.start_near_probability
        self._frame_rng = np.random.default_rng(0)
        self._render_rng = np.random.default_rng(0)
        self.episode_seed = 0
        self._steps = 0
        self._done = True
        self._started = False

    # Episode ----------------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.uint8], dict[str, Any]]:
        """Arm home with the gripper down and open, the object placed from the episode's seed.

        The episode's seed is drawn from the env's generator, which ``seed`` re-seeds; the same
        seed gives the same episode, step for step. ``options["start_near_probability"]`` replaces
        :attr:`EnvConfig.start_near_probability` for this and every later episode (autoresets
        included) until another reset sets it; a near start is drawn from the episode's seed.

        Raises:
            InvalidConfig: for a ``start_near_probability`` outside [0, 1].
        """
        super().reset(seed=seed)
        if options and "start_near_probability" in options:
            self._start_near = _probability(options["start_near_probability"])
        if not self.sim.connected:
            self.sim.connect()
            self.sim.activate()
        self.episode_seed = int(self.np_random.integers(2**31))
        # render() draws from its own stream, so that watching an episode does not change it.
        streams = np.random.SeedSequence(self.episode_seed).spawn(4)
        placement_seed, frame_seed, start_seed, render_seed = streams
        offset = _start_offset(np.random.default_rng(start_seed), self._start_near)
        self.sim.reset(int(placement_seed.generate_state(1)[0]), start_offset=offset)
        self._frame_rng = np.random.default_rng(frame_seed)
        self._render_rng = np.random.default_rng(render_seed)
        # A warm-started QP solver carries the last episode into this one (at 1e-14 rad); a fresh
        # one makes the episode a function of its seed alone.
        self.ik.backend = make_backend(self.ik.config.backend, self.ik.config)
        self.reward.reset()
        self._steps = 0
        self._done = False
        self._started = True
        rgb, depth = self.sim.render(self.config.camera)
        tcp = self.sim.tcp_pose()[:3, 3].copy()
        dis = math.dist(tcp.tolist(), self.sim.object_pose()[:3, 3].tolist())
        return self.processor.reset(rgb, depth), self._info(StepOutcome.RUNNING, tcp, dis)

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.uint8], float, bool, bool, dict[str, Any]]:
        """Move the TCP by ``action * max_step_m`` for one control period, and grasp on reaching.

        Raises:
            InvalidAction: for an action of the wrong shape or with NaN or infinity (nothing moves).
            EpisodeError: before ``reset`` or after the episode ended.
        """
        a = check_action(action)
        if self._done:
            when = "after the episode ended" if self._started else "before reset()"
            raise EpisodeError(f"step() {when}; call reset() first")
        q = self.sim.read_state().positions
        result = self.ik.solve(q, a * self.config.max_step_m)
        self.sim.send(JointCommand(q + result.dq, 1.0))
        self.sim.step()
        self._steps += 1

        outcome, tcp, dis = self.judge(self._steps)
        reward = self.reward(dis, outcome)
        info = self._info(outcome, tcp, dis)
        if outcome is StepOutcome.REACHED:
            info["is_success"] = self.grasp().success
        terminated = outcome in (StepOutcome.REACHED, StepOutcome.OUT_OF_BOUNDS)
        truncated = outcome is StepOutcome.STEP_LIMIT
        self._done = terminated or truncated
        rgb, depth = self.sim.render(self.config.camera)
        return self.processor.step(rgb, depth), float(reward), terminated, truncated, info

    def judge(self, steps: int) -> tuple[StepOutcome, NDArray[np.float64], float]:
        """How the episode stands after ``steps`` control steps: the outcome, TCP position [m], dis [m].

        The single definition of the task's end: the bus's sim node judges its steps with it too.
        """
        tcp = self.sim.tcp_pose()[:3, 3].copy()
        dis = math.dist(tcp.tolist(), self.sim.object_pose()[:3, 3].tolist())
        if dis <= REACH_DISTANCE:
            outcome = StepOutcome.REACHED
        elif not WORKSPACE.contains(tcp, self.config.workspace_tolerance):
            outcome = StepOutcome.OUT_OF_BOUNDS
        elif steps >= self.config.max_steps:
            outcome = StepOutcome.STEP_LIMIT
        else:
            outcome = StepOutcome.RUNNING
        return outcome, tcp, dis

    def _info(self, outcome: StepOutcome, tcp: NDArray[np.float64], dis: float) -> dict[str, Any]:
        return {
            "dis": dis,
            "is_success": False,
            "steps": self._steps,
            "outcome": outcome.value,
            "tcp_position": tcp,
        }

    # Grasp ------------------------------------------------------------------------------------------

    def grasp(self) -> GraspResult:
        """Close the gripper, lift the TCP by ``lift_height``, hold, and judge the grasp.

        Runs the physics for up to ``close_time + squeeze_time + lift_time + hold_time`` [s] of
        simulated time, one control period at a time, the arm driven through the same IK.
        """
        periods = self.grasp_periods()
        while True:
            try:
                next(periods)
            except StopIteration as done:
                result: GraspResult = done.value
                return result
            self.sim.step()

    def grasp_periods(self) -> Generator[None, None, GraspResult]:
        """:meth:`grasp`, one control period at a time: it yields where the simulator is to step.

        The caller steps the simulator once after each yield (the real-time arm node does it once
        a tick, publishing the state between); the generator returns the grasp's result. The grasp
        sends its own set-points (closing, then the lift through the IK), so nothing else may
        drive the arm meanwhile. Stepped through at once, it is :meth:`grasp`, step for step.
        """
        g = self.config.grasp
        period = self.config.control_period
        sim = self.sim
        start_height = float(sim.object_pose()[2, 3])
        q = sim.read_state().positions
        sim.send(JointCommand(q, 0.0))
        for _ in range(math.ceil(g.close_time / period)):
            yield
            if self._fingers_touch():
                break
        for _ in range(math.ceil(g.squeeze_time / period)):
            yield
        start = sim.tcp_pose()[:3, 3].copy()
        lift_steps = max(1, math.ceil(g.lift_time / period))
        for k in range(1, lift_steps + 1):
            goal = start + np.array([0.0, 0.0, g.lift_height * k / lift_steps])
            q = sim.read_state().positions
            sim.send(JointCommand(q + self.ik.solve_to_target(q, goal).dq, 0.0))
            yield
        for _ in range(math.ceil(g.hold_time / period)):
            yield
        lift = float(sim.object_pose()[2, 3]) - start_height
        held = sim.is_held()
        return GraspResult(lift=lift, held=held, success=held and lift >= g.success_lift)

    def _fingers_touch(self) -> bool:
        touching = {
            c.body_a if c.body_b == "object" else c.body_b
            for c in self.sim.contacts()
            if c.involves("object")
        }
        return all(finger in touching for finger in FINGER_BODIES)

    # Cameras ----------------------------------------------------------------------------------------

    def render_camera(
        self, camera: str | None = None, size: int | None = None, *, rng: np.random.Generator | None = None
    ) -> CameraFrame:
        """A frame of ``camera``, ``size`` x ``size`` px (default: the camera's own size).

        ``camera`` is ``scene`` or ``wrist``, by default the observation's. For pixel-based
        baselines and evaluation: the frame carries the camera model a localiser needs, and nothing
        of the simulator's state. Image noise, when randomisation turns it on, comes from the
        episode's seed (or from ``rng``).

        Raises:
            InvalidConfig: for an unknown camera or a non-positive size.
            EpisodeError: before the first ``reset``.
        """
        if camera is None:
            camera = self.config.camera
        if camera not in CAMERAS:
            raise InvalidConfig(f"unknown camera {camera!r}; choose one of {list(CAMERAS)}")
        if size is not None and not (isinstance(size, int) and size >= 1):
            raise InvalidConfig(f"size must be a positive int [px] or None, got {size!r}")
        if not self.sim.connected:
            raise EpisodeError("render_camera() before reset(); call reset() first")
        model = self.sim.camera(camera)
        if size is not None:
            model = model.scaled(size, size)
        rgb, depth = self.sim.renderer.render(model)
        noise_rng = self._frame_rng if rng is None else rng
        rgb, depth = add_noise(rgb, depth, self.config.sim.randomization, noise_rng)
        return CameraFrame(rgb, depth, perception_camera(model))

    def render(self) -> NDArray[np.uint8] | None:
        """In ``rgb_array`` mode the scene camera's colour frame (render_size, render_size, 3) uint8."""
        if self.render_mode is None:
            return None
        return self.render_camera("scene", self.config.render_size, rng=self._render_rng).rgb

    def close(self) -> None:
        """Release the simulator and its GL context."""
        self.sim.disconnect()
