"""Domain randomisation for sim-to-real: light, colours, camera pose jitter and image noise.

Everything is drawn from a generator seeded by the episode's seed, and each part is off unless
``RandomizationConfig`` switches it on, so the same seed gives the same images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.sim_dart.config import RGBA, LightConfig, RandomizationConfig


def _rotation(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) of ``angle`` [rad] about unit ``axis`` (3,) (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    result: NDArray[np.float64] = np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
    return result


def _unit(rng: np.random.Generator) -> NDArray[np.float64]:
    v = rng.normal(size=3)
    result: NDArray[np.float64] = v / np.linalg.norm(v)
    return result


@dataclass(frozen=True, eq=False)
class DomainSample:
    """One draw of the randomised quantities, applied for a whole episode."""

    light: LightConfig
    """Light of this episode."""
    object_color: RGBA | None
    """Object colour, or None to keep the configured one."""
    table_color: RGBA | None
    """Table colour, or None to keep the URDF's."""
    camera_offset: NDArray[np.float64]
    """(4, 4) transform applied to the scene camera: ``world_from_camera @ camera_offset``."""


def sample_domain(
    config: RandomizationConfig,
    rng: np.random.Generator,
    light: LightConfig,
    object_color: RGBA,
    table_color: RGBA,
) -> DomainSample:
    """Draw this episode's light, colours and camera jitter around the nominal values."""
    sampled_light = light
    if config.light:
        direction = -np.asarray(light.direction, dtype=float)
        direction /= np.linalg.norm(direction)
        axis = np.cross(direction, _unit(rng))
        axis /= np.linalg.norm(axis)
        tilted = _rotation(axis, rng.uniform(0.0, config.light_angle)) @ direction
        sampled_light = LightConfig(
            direction=(-float(tilted[0]), -float(tilted[1]), -float(tilted[2])),
            intensity=float(rng.uniform(*config.light_intensity)),
            ambient=light.ambient,
        )
    new_object: RGBA | None = None
    new_table: RGBA | None = None
    if config.colors:
        jitter = config.color_jitter

        def jittered(color: RGBA) -> RGBA:
            rgb = np.clip(np.asarray(color[:3]) + rng.uniform(-jitter, jitter, 3), 0.0, 1.0)
            return (float(rgb[0]), float(rgb[1]), float(rgb[2]), color[3])

        new_object = jittered(object_color)
        new_table = jittered(table_color)
    offset = np.eye(4)
    if config.camera:
        offset[:3, :3] = _rotation(_unit(rng), rng.uniform(0.0, config.camera_rotation))
        offset[:3, 3] = rng.uniform(-config.camera_translation, config.camera_translation, 3)
    return DomainSample(sampled_light, new_object, new_table, offset)


def add_noise(
    rgb: NDArray[np.uint8],
    depth: NDArray[np.float32],
    config: RandomizationConfig,
    rng: np.random.Generator,
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Gaussian noise on an image pair, unless ``config.noise`` is off (then they come back unchanged)."""
    if not config.noise:
        return rgb, depth
    noisy_rgb = np.clip(np.rint(rgb + rng.normal(0.0, config.rgb_noise, rgb.shape)), 0, 255).astype(np.uint8)
    noisy_depth = (depth + rng.normal(0.0, config.depth_noise, depth.shape)).astype(np.float32)
    return noisy_rgb, np.maximum(noisy_depth, 0.0)
