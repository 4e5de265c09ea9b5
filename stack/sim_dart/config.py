"""Typed configuration of the simulator: one dataclass per component, a docstring per field."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from stack.sim_dart.exceptions import SimConfigError

RGBA = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

MAX_GRASP_WIDTH = 0.08
"""Widest object the gripper takes [m]: the fingers open to 9 cm, with 1 cm to spare."""


def _finite(value: object) -> bool:
    """Whether ``value`` is a finite real number (NaN passes ``x <= 0`` checks, so every check asks this)."""
    try:
        return math.isfinite(value)  # type: ignore[arg-type]
    except TypeError:
        return False


@dataclass(frozen=True)
class PhysicsConfig:
    """DART's integration and the joint servos."""

    time_step: float = 0.004
    """Physics step [s]; up to 6 ms keeps the grasp stable (the grasp task runs at 6 ms); from
    8 ms grasped cubes begin to slip out (``bench/time_step.py``)."""
    control_period: float = 0.02
    """One control period [s]: ``SimDriver.step`` runs ``control_period / time_step`` physics steps."""
    gravity: Vec3 = (0.0, 0.0, -9.81)
    """Gravity in the world [m/s^2]."""
    collision_detector: str = "ode"
    """DART collision detector: ``ode`` (box-box, cylinders), ``bullet``, ``dart`` or ``fcl``."""
    arm_gain: float = 12.0
    """Servo gain Kp of the arm joints [1/s]: velocity command Kp (q* - q), capped by the URDF limits."""
    finger_gain: float = 20.0
    """Servo gain of the fingers [1/s]."""
    finger_centring_gain: float = 150.0
    """Gain [1/s] that keeps the two fingers symmetric, as the linkage of a one-motor gripper does."""
    finger_friction: float = 1.2
    """Friction coefficient of the finger pads and the palm."""
    table_friction: float = 0.6
    """Friction coefficient of the table and the floor."""
    collide_bodies: tuple[str, ...] = ("link_5", "link_6", "gripper_base", "finger_left", "finger_right")
    """Arm links that take part in contacts; the others pass through the scene, which saves time."""
    scene_collide_bodies: tuple[str, ...] = ("table", "floor")
    """Scene links that take part in contacts."""
    frame_mass: float = 1e-3
    """Mass given to the URDF's massless frames (flange, tcp, wrist_camera) [kg]."""

    def __post_init__(self) -> None:
        if not (_finite(self.time_step) and 1e-4 <= self.time_step <= 0.01):
            raise SimConfigError(f"time_step must lie in [0.1, 10] ms, got {self.time_step} s")
        if not _finite(self.control_period):
            raise SimConfigError(
                f"control_period must be a finite time [s] of at least time_step, got {self.control_period}"
            )
        if self.control_period < self.time_step:
            raise SimConfigError(
                f"control_period ({self.control_period} s) is shorter than time_step ({self.time_step} s)"
            )
        gains = (self.arm_gain, self.finger_gain, self.finger_centring_gain)
        if (
            not all(map(_finite, gains))
            or self.arm_gain <= 0
            or self.finger_gain <= 0
            or self.finger_centring_gain < 0
        ):
            raise SimConfigError(
                "servo gains must be finite and positive [1/s] (finger_centring_gain >= 0), got "
                f"arm_gain={self.arm_gain}, finger_gain={self.finger_gain}, "
                f"finger_centring_gain={self.finger_centring_gain}"
            )
        for name in ("finger_friction", "table_friction"):
            value = getattr(self, name)
            if not (_finite(value) and value >= 0):
                raise SimConfigError(f"{name} must be a finite friction coefficient >= 0, got {value}")
        if len(self.gravity) != 3 or not all(map(_finite, self.gravity)):
            raise SimConfigError(f"gravity must be 3 finite values [m/s^2], got {self.gravity}")
        if not (_finite(self.frame_mass) and self.frame_mass > 0):
            raise SimConfigError(f"frame_mass must be finite and positive [kg], got {self.frame_mass}")

    @property
    def steps_per_control(self) -> int:
        """Physics steps in one control period."""
        return max(1, round(self.control_period / self.time_step))

    @property
    def stepped_period(self) -> float:
        """Simulated time of one ``SimDriver.step`` [s]: ``control_period`` rounded to whole physics steps."""
        return self.steps_per_control * self.time_step


@dataclass(frozen=True)
class ObjectConfig:
    """The target object and where it is placed."""

    shape: str = "box"
    """Shape name: ``box``, ``cylinder`` (upright) or ``sphere`` (see ``world.OBJECT_SHAPES``)."""
    size: Vec3 = (0.04, 0.04, 0.04)
    """Box: edge lengths (x, y, z); cylinder: (diameter, diameter, height); sphere: (diameter, ., .) [m]."""
    mass: float = 0.1
    """Mass [kg]."""
    friction: float = 1.2
    """Friction coefficient."""
    color: RGBA = (0.85, 0.1, 0.1, 1.0)
    """Colour (r, g, b, a) in [0, 1]."""
    margin: float = 0.04
    """Distance kept from the workspace box's sides when placing the object [m]."""
    yaw_range: float = 0.0
    """The object's yaw is drawn from [-yaw_range, yaw_range] [rad]; 0 keeps it square to the world."""
    reachable_only: bool = True
    """Redraw placements where the TCP cannot reach the object's centre with the gripper pointing down
    (the arm's reach is marginal at the box's far corners)."""

    def __post_init__(self) -> None:
        if (
            len(self.size) != 3
            or not all(map(_finite, (*self.size, self.mass)))
            or min(self.size) <= 0
            or self.mass <= 0
        ):
            raise SimConfigError(
                f"object size (3 values) and mass must be finite and positive, got {self.size}, {self.mass}"
            )
        if max(self.size[:2]) >= MAX_GRASP_WIDTH:
            raise SimConfigError(
                f"object width {max(self.size[:2])} m does not fit between the open fingers "
                f"(at most {MAX_GRASP_WIDTH} m)"
            )
        if not (_finite(self.friction) and self.friction >= 0):
            raise SimConfigError(f"object friction must be a finite coefficient >= 0, got {self.friction}")
        if not (_finite(self.margin) and _finite(self.yaw_range)) or self.margin < 0 or self.yaw_range < 0:
            raise SimConfigError(
                f"object margin and yaw_range must be finite and >= 0, got {self.margin}, {self.yaw_range}"
            )


OBJECT_PRESETS: dict[str, ObjectConfig] = {
    "cube": ObjectConfig(),
    "small_cube": ObjectConfig(size=(0.03, 0.03, 0.03), mass=0.05),
    "large_cube": ObjectConfig(size=(0.05, 0.05, 0.05), mass=0.2),
    "cylinder": ObjectConfig(shape="cylinder", size=(0.04, 0.04, 0.06), mass=0.1),
    "sphere": ObjectConfig(shape="sphere", size=(0.045, 0.045, 0.045), mass=0.08),
}
"""Named target objects; ``cube`` (4 cm) is the default."""


@dataclass(frozen=True)
class SceneCameraConfig:
    """The fixed camera that sees the whole workspace box and the gripper over it."""

    width: int = 84
    """Image width [px]."""
    height: int = 84
    """Image height [px]."""
    eye: Vec3 = (0.6, -1.2, 1.2)
    """Camera position in the world [m]: beside the table and above it, so the forearm hides no gripper."""
    target: Vec3 = (0.6, 0.1, 0.2)
    """Point the optical axis passes through [m]; centres the workspace box in the image."""
    up: Vec3 = (0.0, 0.0, 1.0)
    """World direction that points to the top of the image."""
    fov_y: float = math.radians(33.0)
    """Vertical field of view [rad]; the whole workspace box fits, a 4 cm cube spans 3-4 px at 84 px."""
    near: float = 0.05
    """Near clip [m]."""
    far: float = 5.0
    """Far clip [m]; depth of pixels that see nothing."""


@dataclass(frozen=True)
class WristCameraConfig:
    """The camera on the wrist (URDF frame ``wrist_camera``), looking down past the fingers."""

    width: int = 84
    """Image width [px]."""
    height: int = 84
    """Image height [px]."""
    fov_y: float = math.radians(115.0)
    """Vertical field of view [rad], a wide-angle lens: from 20 cm above the table it sees the whole
    table area, so the target is in view from the task's home pose."""
    near: float = 0.01
    """Near clip [m]."""
    far: float = 3.0
    """Far clip [m]."""


@dataclass(frozen=True)
class LightConfig:
    """A directional light plus ambient light (Lambert shading)."""

    direction: Vec3 = (-0.3, 0.2, -1.0)
    """Direction the light travels in the world (need not be unit)."""
    intensity: float = 0.75
    """Diffuse intensity."""
    ambient: float = 0.35
    """Ambient intensity."""


@dataclass(frozen=True)
class RendererConfig:
    """The OpenGL renderer."""

    backend: str | None = None
    """``osmesa``, ``egl``, or None to choose from ``PYOPENGL_PLATFORM`` and what is installed."""
    light: LightConfig = field(default_factory=LightConfig)
    """Nominal lighting."""
    background: RGBA = (0.55, 0.62, 0.70, 1.0)
    """Colour of pixels that see nothing."""
    segments: int = 24
    """Facets around cylinders, cones, capsules and spheres."""
    facet_lighting: bool = True
    """Light boxes (each triangle one normal) once per triangle rather than per fragment: the same
    pixels, a tenth off an 84 px wrist frame on llvmpipe."""
    draw_first: tuple[str, ...] = ("table",)
    """Bodies drawn before the other bodies of their skeleton. A surface that hides much of what lies
    behind it (the table hides most of the floor) spares the shading of the hidden fragments, which
    the depth test then rejects first: about 15 % of an 84 px frame on llvmpipe. The order decides
    only where two bodies show the same depth; the table meets the floor and the pedestal nowhere a
    camera above the table sees, so the images are the same in either order."""


@dataclass(frozen=True)
class RandomizationConfig:
    """Domain randomisation for sim-to-real; every part is off by default and drawn from the reset seed."""

    light: bool = False
    """Randomise the light direction and intensity."""
    light_angle: float = math.radians(25.0)
    """Largest tilt of the light direction from nominal [rad]."""
    light_intensity: tuple[float, float] = (0.5, 1.0)
    """Range of the diffuse intensity."""
    colors: bool = False
    """Randomise the object's and the table's colours."""
    color_jitter: float = 0.15
    """Largest change of each colour channel (the default red object stays red-dominant)."""
    camera: bool = False
    """Jitter the scene camera's pose."""
    camera_translation: float = 0.02
    """Largest camera displacement per axis [m]."""
    camera_rotation: float = math.radians(2.0)
    """Largest camera rotation about a random axis [rad]."""
    noise: bool = False
    """Add Gaussian image noise."""
    rgb_noise: float = 3.0
    """Standard deviation of the RGB noise [intensity levels of 0-255]."""
    depth_noise: float = 0.002
    """Standard deviation of the depth noise [m]."""

    @classmethod
    def all_on(cls) -> RandomizationConfig:
        """Every randomisation enabled with the default magnitudes."""
        return cls(light=True, colors=True, camera=True, noise=True)


@dataclass(frozen=True)
class SimConfig:
    """The whole simulator."""

    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    """Integration and servos."""
    object: ObjectConfig = field(default_factory=ObjectConfig)
    """The target object."""
    scene_camera: SceneCameraConfig = field(default_factory=SceneCameraConfig)
    """The fixed camera."""
    wrist_camera: WristCameraConfig = field(default_factory=WristCameraConfig)
    """The camera on the wrist."""
    renderer: RendererConfig = field(default_factory=RendererConfig)
    """The renderer."""
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    """Domain randomisation (off by default)."""
    home_tcp: Vec3 = (0.6, 0.0, 0.3)
    """TCP position at reset [m], gripper pointing down; solved to joint positions once per world."""
    home_yaw: float = math.pi / 2
    """Gripper yaw at reset [rad] (flange x from world x): the fingers close along world x, so the
    scene camera, beside the table, looks into the gap between them."""
    home_positions: tuple[float, ...] | None = None
    """Arm joint positions at reset [rad], shape (6,); None solves them from ``home_tcp``."""

    def __post_init__(self) -> None:
        if len(self.home_tcp) != 3 or not all(map(_finite, self.home_tcp)):
            raise SimConfigError(f"home_tcp must be 3 finite coordinates [m], got {self.home_tcp}")
        if not _finite(self.home_yaw):
            raise SimConfigError(f"home_yaw must be a finite angle [rad], got {self.home_yaw}")
