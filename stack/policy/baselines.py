"""Baseline policies for evaluation: random actions, and a scripted reach from pixels.

Every policy has the same call, ``policy(obs, info) -> action``: ``obs`` (4, 84, 84) uint8 and the
env's ``info`` in, an action (3,) float32 in [-1, 1] out.

``ScriptedPolicy`` sees the target only through a camera: at the start of each episode it renders
one higher-resolution frame of the scene camera (``ArmGraspEnv.render_camera``), finds the cube in
it with ``stack.perception.TargetLocalizer``, moves the TCP over the estimate, looks once more from
there (about 1 mm error at 256 px with the gripper out of the way) and goes straight down. It reads
the TCP position from ``info["tcp_position"]`` (forward kinematics of the measured joints, as on a
real arm) and nothing of the simulator's state.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from stack.perception import TargetEstimate, TargetLocalizer
from stack.policy.env import ACTION_DIM, CAMERAS, ArmGraspEnv
from stack.policy.exceptions import InvalidConfig, PolicyError

Action = NDArray[np.float32]


class Policy(Protocol):
    """A policy: an action (3,) float32 in [-1, 1] from an observation (4, 84, 84) uint8 and ``info``."""

    def __call__(self, obs: NDArray[np.uint8], info: Mapping[str, Any]) -> Action: ...


class RandomPolicy:
    """Uniform random actions in [-1, 1]^3 from its own seeded generator."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: NDArray[np.uint8], info: Mapping[str, Any]) -> Action:
        return self.rng.uniform(-1.0, 1.0, ACTION_DIM).astype(np.float32)


@dataclass
class ScriptedConfig:
    """How the scripted policy looks for the target and moves to it."""

    camera: str = "scene"
    """Camera it localises the target with: ``scene`` (fixed) or ``wrist``."""
    size: int = 256
    """Side of the frame it localises in [px]; below about 256 px the scene camera's error nears 1 cm."""
    hover: float = 0.10
    """Height above the target's centre of the point it first moves to [m]. From there the camera
    sees the cube clear of the gripper, and the fingers come down around the cube instead of
    sweeping into it."""
    align_tolerance: float = 0.01
    """Distance from the point above the target, horizontally and vertically, at which the policy
    looks again (once) and then descends [m]."""
    gain: float = 1.5
    """Proportional gain: action = gain * (waypoint - tcp) / max_step_m, clipped to [-1, 1]."""

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise InvalidConfig(f"unknown camera {self.camera!r}; choose one of {list(CAMERAS)}")
        if self.size < 16 or self.hover < 0.0 or self.align_tolerance <= 0.0 or self.gain <= 0.0:
            raise InvalidConfig(
                "ScriptedConfig needs size >= 16 px, hover >= 0 m, align_tolerance > 0 m, gain > 0"
            )


class ScriptedPolicy:
    """Localise the cube from pixels, move over it, look again, then go straight down onto it.

    At home the gripper can hide part of the cube from the scene camera, which moves the first
    estimate by up to a few cm; seen again from above it, with the gripper out of the line of
    sight, the estimate is good to about 1 mm.

    Args:
        env: the environment it acts in (a ``gym.make`` wrapper or the ``ArmGraspEnv`` itself); it
            renders frames through ``env.unwrapped.render_camera``.
        config: camera, frame size and approach.
        localizer: the target localiser (default: ``TargetLocalizer()`` for the red cube).
    """

    def __init__(
        self, env: gym.Env, config: ScriptedConfig | None = None, localizer: TargetLocalizer | None = None
    ) -> None:
        unwrapped = env.unwrapped
        if not isinstance(unwrapped, ArmGraspEnv):
            raise InvalidConfig(
                f"ScriptedPolicy needs an ArmGraspEnv (stack/ArmGrasp-v0), got {type(unwrapped).__name__}"
            )
        self.env = unwrapped
        self.config = config if config is not None else ScriptedConfig()
        self.localizer = localizer if localizer is not None else TargetLocalizer()
        self.target: TargetEstimate | None = None
        """This episode's estimate of the cube's centre, None until found."""
        self.refined = False
        """Whether this episode's estimate was taken again from above the cube."""
        self.descending = False
        self.misses = 0
        """Frames in which the target was not found, over the policy's life."""

    def reset(self) -> None:
        """Forget the target; called by the policy itself when ``info["steps"]`` is 0."""
        self.target = None
        self.refined = False
        self.descending = False

    def locate(self) -> TargetEstimate | None:
        """The target's estimate from one frame of the configured camera, or None when not seen."""
        frame = self.env.render_camera(self.config.camera, self.config.size)
        estimate = self.localizer.locate(frame.rgb, frame.depth, frame.camera)
        if estimate is None:
            self.misses += 1
        return estimate

    def __call__(self, obs: NDArray[np.uint8], info: Mapping[str, Any]) -> Action:
        if info["steps"] == 0:
            self.reset()
        if self.target is None:
            self.target = self.locate()
            if self.target is None:
                return np.zeros(ACTION_DIM, dtype=np.float32)  # look again after the next step
        c = self.config
        tcp = np.asarray(info["tcp_position"], dtype=np.float64)
        above = self.target.position_world + np.array([0.0, 0.0, c.hover])
        if not self.descending and np.all(np.abs(above - tcp) <= c.align_tolerance):
            if self.refined:
                self.descending = True
            else:
                self.refined = True
                self.target = self.locate() or self.target
                above = self.target.position_world + np.array([0.0, 0.0, c.hover])
        waypoint = self.target.position_world if self.descending else above
        action = c.gain * (waypoint - tcp) / self.env.config.max_step_m
        return np.clip(action, -1.0, 1.0).astype(np.float32)


BASELINES: dict[str, Callable[[gym.Env, int], Policy]] = {
    "random": lambda env, seed: RandomPolicy(seed),
    "scripted": lambda env, seed: ScriptedPolicy(env),
}
"""Baseline name -> factory ``(env, seed) -> policy``."""


def make_baseline(name: str, env: gym.Env, seed: int = 0) -> Policy:
    """The baseline called ``name`` acting in ``env``.

    Raises:
        InvalidConfig: for an unknown name, listing the known ones.
    """
    if name not in BASELINES:
        raise InvalidConfig(f"unknown baseline {name!r}; choose one of {sorted(BASELINES)}")
    return BASELINES[name](env, seed)


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode."""

    seed: int
    """Reset seed."""
    episode_return: float
    """Sum of the rewards."""
    steps: int
    """Steps used."""
    success: bool
    """``info["is_success"]`` at the end: the grasp lifted and held the object."""
    outcome: str
    """How the episode ended: ``reached``, ``out_of_bounds`` or ``step_limit``."""
    final_dis: float
    """TCP-to-object distance at the end [m]."""


def run_episode(env: gym.Env, policy: Policy, seed: int, step_limit: int = 10_000) -> EpisodeResult:
    """Play one episode from ``env.reset(seed=seed)`` to its end (``ArmGraspEnv`` bounds its length).

    Raises:
        PolicyError: when the episode has not ended after ``step_limit`` steps.
    """
    obs, info = env.reset(seed=seed)
    total = 0.0
    for _ in range(step_limit):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += float(reward)
        if terminated or truncated:
            return EpisodeResult(
                seed=seed,
                episode_return=total,
                steps=int(info["steps"]),
                success=bool(info["is_success"]),
                outcome=str(info["outcome"]),
                final_dis=float(info["dis"]),
            )
    raise PolicyError(
        f"the episode from seed {seed} did not end within {step_limit} steps; does the env bound it?"
    )


def evaluate(env: gym.Env, policy: Policy, seeds: Iterable[int]) -> list[EpisodeResult]:
    """One episode per seed, in order."""
    return [run_episode(env, policy, seed) for seed in seeds]


def success_rate(results: Iterable[EpisodeResult]) -> float:
    """Share of successful episodes, 0..1 (0 for none)."""
    flags = [r.success for r in results]
    return float(np.mean(flags)) if flags else 0.0
