import numpy as np
import pytest

from stack.sim_dart.config import LightConfig, RandomizationConfig
from stack.sim_dart.randomization import add_noise, sample_domain

LIGHT = LightConfig()
RED = (0.85, 0.1, 0.1, 1.0)
WOOD = (0.55, 0.42, 0.3, 1.0)


def draw(config: RandomizationConfig, seed: int):
    return sample_domain(config, np.random.default_rng(seed), LIGHT, RED, WOOD)


def test_everything_is_nominal_when_off() -> None:
    sample = draw(RandomizationConfig(), 0)
    assert sample.light == LIGHT
    assert sample.object_color is None and sample.table_color is None
    np.testing.assert_array_equal(sample.camera_offset, np.eye(4))


def test_draws_repeat_with_the_seed() -> None:
    config = RandomizationConfig.all_on()
    a, b, c = draw(config, 5), draw(config, 5), draw(config, 6)
    assert a.light == b.light and a.object_color == b.object_color and a.table_color == b.table_color
    np.testing.assert_array_equal(a.camera_offset, b.camera_offset)
    assert a.light != c.light


@pytest.mark.parametrize("seed", range(20))
def test_draws_stay_within_their_ranges(seed: int) -> None:
    config = RandomizationConfig.all_on()
    sample = draw(config, seed)
    nominal = -np.asarray(LIGHT.direction) / np.linalg.norm(LIGHT.direction)
    drawn = -np.asarray(sample.light.direction)
    tilt = np.arccos(np.clip(nominal @ drawn / np.linalg.norm(drawn), -1, 1))
    assert tilt <= config.light_angle + 1e-9
    assert config.light_intensity[0] <= sample.light.intensity <= config.light_intensity[1]
    for drawn_color, nominal_color in ((sample.object_color, RED), (sample.table_color, WOOD)):
        assert drawn_color is not None
        assert np.all(np.abs(np.subtract(drawn_color, nominal_color)) <= config.color_jitter + 1e-9)
    rotation, shift = sample.camera_offset[:3, :3], sample.camera_offset[:3, 3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    angle = np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))
    assert angle <= config.camera_rotation + 1e-9
    assert np.all(np.abs(shift) <= config.camera_translation)


def test_noise_has_the_configured_spread() -> None:
    rgb = np.full((84, 84, 3), 128, dtype=np.uint8)
    depth = np.full((84, 84), 1.0, dtype=np.float32)
    same_rgb, same_depth = add_noise(rgb, depth, RandomizationConfig(), np.random.default_rng(0))
    assert same_rgb is rgb and same_depth is depth
    config = RandomizationConfig(noise=True)
    noisy_rgb, noisy_depth = add_noise(rgb, depth, config, np.random.default_rng(0))
    assert noisy_rgb.dtype == np.uint8 and noisy_depth.dtype == np.float32
    assert np.std(noisy_rgb.astype(float)) == pytest.approx(config.rgb_noise, rel=0.15)
    assert np.std(noisy_depth) == pytest.approx(config.depth_noise, rel=0.15)
    near_zero = np.zeros((84, 84), dtype=np.float32)
    assert np.all(add_noise(rgb, near_zero, config, np.random.default_rng(1))[1] >= 0.0)
