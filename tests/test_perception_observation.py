"""Observation processors: shapes, depth scaling, resizing, frame stacking, registry and bad inputs."""

import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

from stack.perception import (
    PROCESSORS,
    FrameStack,
    Gray4Processor,
    PerceptionConfig,
    PerceptionError,
    RgbdProcessor,
    depth_to_uint8,
    make_processor,
)

NEAR, FAR = 0.2, 2.0


def frames(seed: int, h: int = 84, w: int = 84) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(NEAR, FAR, (h, w)).astype(np.float32)
    return rgb, depth


@pytest.mark.parametrize("mode", sorted(PROCESSORS))
def test_observations_are_4x84x84_uint8_channels_first(mode: str) -> None:
    processor = make_processor(PerceptionConfig(mode=mode))
    assert processor.observation_shape == (4, 84, 84)
    for seed, method in enumerate((processor.reset, processor.step, processor.step)):
        obs = method(*frames(seed))
        assert obs.shape == (4, 84, 84)
        assert obs.dtype == np.uint8
        assert obs.flags.c_contiguous


def test_registry_builds_the_named_processor_and_refuses_unknown_names() -> None:
    assert isinstance(make_processor(PerceptionConfig(mode="rgbd")), RgbdProcessor)
    assert isinstance(make_processor(PerceptionConfig(mode="gray4")), Gray4Processor)
    with pytest.raises(PerceptionError, match=r"unknown observation mode 'rgb'.*\['gray4', 'rgbd'\]"):
        make_processor(PerceptionConfig(mode="rgb"))


def test_rgbd_keeps_colour_and_scales_depth_linearly() -> None:
    rgb, _ = frames(0)
    depth = np.linspace(NEAR, FAR, 84 * 84, dtype=np.float32).reshape(84, 84)
    obs = RgbdProcessor(PerceptionConfig(depth_range=(NEAR, FAR))).reset(rgb, depth)
    np.testing.assert_array_equal(obs[:3], rgb.transpose(2, 0, 1))
    expected = np.round((depth - NEAR) / (FAR - NEAR) * 255.0)
    assert np.abs(obs[3].astype(int) - expected).max() <= 1
    assert obs[3, 0, 0] == 0
    assert obs[3, -1, -1] == 255


def test_bgr_frames_are_reordered_to_rgb() -> None:
    rgb, depth = frames(1)
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    obs_rgb = RgbdProcessor().reset(rgb, depth)
    obs_bgr = RgbdProcessor(PerceptionConfig(color_order="bgr")).reset(bgr, depth)
    np.testing.assert_array_equal(obs_rgb, obs_bgr)
    gray_rgb = Gray4Processor().reset(rgb)
    gray_bgr = Gray4Processor(PerceptionConfig(mode="gray4", color_order="bgr")).reset(bgr)
    np.testing.assert_array_equal(gray_rgb, gray_bgr)


def test_depth_clips_at_the_range_and_marks_missing_readings() -> None:
    depth = np.array([[0.05, NEAR, 1.1, FAR, 9.0, np.inf, 0.0, np.nan, -1.0, -np.inf]], dtype=np.float32)
    out = depth_to_uint8(np.repeat(depth, 10, axis=0), (NEAR, FAR), 10, missing=7)
    # Below near -> 0, beyond far -> 255, no reading (inf, 0, NaN, negative) -> the missing value.
    np.testing.assert_array_equal(out[0], [0, 0, 128, 255, 255, 7, 7, 7, 7, 7])


def test_missing_depth_does_not_leak_through_a_resize() -> None:
    depth = np.full((168, 168), NEAR, dtype=np.float32)
    depth[40:44, 40:44] = np.nan
    out = depth_to_uint8(depth, (NEAR, FAR), 84, missing=255)
    # A 2x area resize: the NaN block becomes 2x2 missing pixels, everything else stays at near.
    np.testing.assert_array_equal(np.argwhere(out == 255), [[20, 20], [20, 21], [21, 20], [21, 21]])
    assert np.count_nonzero(out) == 4


def test_large_frames_are_resized_with_area_averaging() -> None:
    rgb = np.zeros((480, 640, 3), dtype=np.uint8)
    rgb[:, 320:] = 200  # right half bright
    depth = np.full((480, 640), 1.1, dtype=np.float32)
    obs = RgbdProcessor().reset(rgb, depth)
    assert obs.shape == (4, 84, 84)
    assert np.all(obs[:3, :, :42] == 0)
    assert np.all(obs[:3, :, 42:] == 200)
    np.testing.assert_array_equal(obs[3], 128)
    expected = cv2.resize(rgb, (84, 84), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
    np.testing.assert_array_equal(obs[:3], expected)


def test_crop_square_keeps_the_centre_of_a_wide_frame() -> None:
    rgb = np.full((120, 200, 3), 50, dtype=np.uint8)
    rgb[:, :40] = 255  # side bands that a centred 120x120 crop removes
    rgb[:, 160:] = 255
    depth = np.full((120, 200), 1.0, dtype=np.float32)
    cropped = RgbdProcessor(PerceptionConfig(crop_square=True)).reset(rgb, depth)
    squeezed = RgbdProcessor(PerceptionConfig(crop_square=False)).reset(rgb, depth)
    assert np.all(cropped[:3] == 50)
    assert squeezed[:3].max() == 255


def test_gray4_reset_fills_the_stack_and_steps_shift_it() -> None:
    processor = Gray4Processor(PerceptionConfig(mode="gray4"))
    shots = [np.full((84, 84, 3), value, dtype=np.uint8) for value in (10, 60, 110, 160, 210, 30)]
    obs = processor.reset(shots[0])
    np.testing.assert_array_equal(obs[:, 0, 0], [10, 10, 10, 10])
    expected_history = [[10, 10, 10, 60], [10, 10, 60, 110], [10, 60, 110, 160], [60, 110, 160, 210]]
    for shot, expected in zip(shots[1:5], expected_history, strict=True):
        obs = processor.step(shot)
        np.testing.assert_array_equal(obs[:, 0, 0], expected)
    # A new episode forgets the old frames entirely.
    obs = processor.reset(shots[5])
    np.testing.assert_array_equal(obs[:, 0, 0], [30, 30, 30, 30])


def test_gray4_uses_the_luma_of_the_frame_and_ignores_depth() -> None:
    rgb, depth = frames(3)
    obs = Gray4Processor().reset(rgb, depth)
    np.testing.assert_array_equal(obs[0], cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    red = np.zeros((84, 84, 3), dtype=np.uint8)
    red[..., 0] = 255
    assert Gray4Processor().reset(red)[3, 0, 0] == 76  # 0.299 * 255


def test_returned_observations_do_not_alias_the_stack() -> None:
    processor = Gray4Processor()
    obs = processor.reset(np.full((84, 84, 3), 90, dtype=np.uint8))
    obs[:] = 0
    nxt = processor.step(np.full((84, 84, 3), 90, dtype=np.uint8))
    assert np.all(nxt == 90)


def test_gray4_step_before_reset_says_to_reset() -> None:
    with pytest.raises(PerceptionError, match="before reset"):
        Gray4Processor().step(frames(0)[0])


def test_frame_stack_checks_shapes() -> None:
    stack = FrameStack(3, (4, 5))
    with pytest.raises(PerceptionError, match="before reset"):
        stack.push(np.zeros((4, 5), dtype=np.uint8))
    with pytest.raises(PerceptionError, match=r"shape \(5, 4\)"):
        stack.reset(np.zeros((5, 4), dtype=np.uint8))
    out = stack.reset(np.ones((4, 5), dtype=np.uint8))
    assert out.shape == (3, 4, 5)
    with pytest.raises(PerceptionError, match="at least 1"):
        FrameStack(0, (4, 5))


def test_strided_and_reversed_views_are_accepted() -> None:
    rgb, depth = frames(4, 100, 100)
    obs = RgbdProcessor().reset(rgb[::-1, :, ::-1], depth[:, ::-1])
    assert obs.shape == (4, 84, 84)


def test_float64_depth_gives_the_same_observation() -> None:
    rgb, depth = frames(6)
    np.testing.assert_array_equal(
        RgbdProcessor().reset(rgb, depth), RgbdProcessor().reset(rgb, depth.astype(float))
    )


def test_nan_depth_is_no_reading_not_an_error() -> None:
    rgb, _ = frames(5)
    obs = RgbdProcessor().reset(rgb, np.full((84, 84), np.nan, dtype=np.float32))
    assert np.all(obs[3] == 255)


@pytest.mark.parametrize(
    ("rgb", "depth", "message"),
    [
        (np.zeros((84, 84), np.uint8), np.ones((84, 84), np.float32), r"shape \(H, W, 3\)"),
        (np.zeros((84, 84, 4), np.uint8), np.ones((84, 84), np.float32), "alpha"),
        (np.zeros((84, 84, 3), np.float32), np.ones((84, 84), np.float32), "must be uint8"),
        ([[0, 0, 0]], np.ones((84, 84), np.float32), "numpy array"),
        (np.zeros((84, 84, 3), np.uint8), np.ones((80, 84), np.float32), "pass matching frames"),
        (np.zeros((84, 84, 3), np.uint8), np.ones((84, 84), np.uint16), r"/ 1000"),
        (np.zeros((84, 84, 3), np.uint8), None, "needs a depth frame"),
    ],
)
def test_bad_frames_get_a_clear_error(rgb: object, depth: object, message: str) -> None:
    with pytest.raises(PerceptionError, match=message):
        RgbdProcessor().reset(rgb, depth)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"depth_range": (1.0, 0.5)}, "near < far"),
        ({"depth_range": (0.1, float("inf"))}, "finite"),
        ({"size": 0}, "positive int"),
        ({"missing_depth": 300}, "0..255"),
        ({"color_order": "rgba"}, "'rgb' or 'bgr'"),
    ],
)
def test_bad_config_is_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(PerceptionError, match=message):
        PerceptionConfig(**kwargs)  # type: ignore[arg-type]


def test_perception_imports_no_simulator_bus_or_learning_library() -> None:
    code = textwrap.dedent(
        """
        import sys
        import stack.perception  # `import stack` registers the gymnasium env, so gymnasium may load
        heavy = {"dartpy", "torch", "zenoh", "OpenGL", "pinocchio"}
        print(sorted(heavy & {name.split(".")[0] for name in sys.modules}))
        """
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_missing_readings_are_left_out_of_the_resize_average() -> None:
    valid_only = depth_to_uint8(np.full((168, 168), 1.1, np.float32), (NEAR, FAR), 84)
    for hole in (0.0, np.nan, np.inf, -1.0):
        depth = np.full((168, 168), 1.1, dtype=np.float32)
        depth[0::2, 0::2] = hole  # one reading in four missing: every 2x2 block keeps three
        np.testing.assert_array_equal(depth_to_uint8(depth, (NEAR, FAR), 84, missing=255), valid_only)
    # A block with fewer than half its readings is missing; one with half is their mean.
    depth = np.full((168, 168), 1.1, dtype=np.float32)
    depth[0:2, 0:2] = [[np.nan, np.nan], [np.nan, 1.1]]
    depth[0:2, 2:4] = [[np.nan, np.nan], [0.2, 2.0]]
    out = depth_to_uint8(depth, (NEAR, FAR), 84, missing=7)
    assert out[0, 0] == 7 and out[0, 1] == 128
    np.testing.assert_array_equal(out[1:], valid_only[1:])


def test_frames_with_every_reading_resize_as_a_plain_area_average() -> None:
    _, depth = frames(4, 168, 120)
    scaled = np.clip((depth - NEAR) * np.float32(255.0 / (FAR - NEAR)), 0, 255)
    expected = (cv2.resize(scaled, (84, 84), interpolation=cv2.INTER_AREA) + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(depth_to_uint8(depth, (NEAR, FAR), 84), expected)


@pytest.mark.parametrize("mode", sorted(PROCESSORS))
@pytest.mark.parametrize("shape", [(0, 84, 3), (84, 0, 3), (0, 0, 3)])
def test_empty_frames_are_refused_with_their_shape(mode: str, shape: tuple[int, int, int]) -> None:
    processor = make_processor(PerceptionConfig(mode=mode))
    with pytest.raises(PerceptionError, match=rf"rgb is empty, shape \({shape[0]}, {shape[1]}, 3\).*one row"):
        processor.reset(np.zeros(shape, np.uint8), np.zeros(shape[:2], np.float32))
