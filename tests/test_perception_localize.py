"""Target localisation on ray-cast frames of a cube on the table: accuracy, misses, base frame, bad inputs.

The frames come from an exact ray caster written here (table plane plus the six faces of a yawed
cube, z-buffered, Lambert-shaded), so the true cube centre is known to machine precision.
"""

import math

import cv2
import numpy as np
import pytest

from stack.perception import (
    CameraModel,
    PerceptionError,
    TargetConfig,
    TargetLocalizer,
    world_from_base,
)
from stack.robot import scene

CUBE = 0.04
RED = (210, 25, 20)
GREY = (158, 163, 168)
ORANGE = (242, 115, 13)  # the arm's colour: must never be taken for the target
LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
FOVY = math.radians(60.0)

SCENE_CAMERAS = {
    "front": ((1.6, 0.0, 1.0), (0.6, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "side": ((0.6, -1.3, 0.8), (0.6, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "overhead": ((0.6, 0.0, 1.4), (0.6, 0.0, 0.0), (-1.0, 0.0, 0.0)),
}
"""eye, target, up [m] of fixed cameras that see the whole workspace."""


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def render(
    camera: CameraModel,
    centre: np.ndarray,
    yaw: float = 0.0,
    color: tuple[int, int, int] = RED,
    size: float = CUBE,
    supersample: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """rgb (H, W, 3) uint8 and z-depth (H, W) float32 [m] of a cube on the table plane z = 0.

    ``supersample`` k renders k x k samples per pixel and averages the colour (anti-aliased edges, as
    with multisampling), keeping the depth of the centre sample.
    """
    if supersample > 1:
        k = supersample
        rgb, depth = render(camera.scaled(k * camera.width, k * camera.height), centre, yaw, color, size)
        small = cv2.resize(rgb, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
        return small, np.ascontiguousarray(depth[k // 2 :: k, k // 2 :: k])
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    rotation, origin = camera.world_from_camera[:3, :3], camera.world_from_camera[:3, 3]
    per_depth = np.stack(((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)), axis=-1)
    ray = per_depth @ rotation.T  # world displacement per metre of z-depth
    depth = np.full(u.shape, np.inf)
    rgb = np.zeros((*u.shape, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        z_table = -origin[2] / ray[..., 2]
    on_table = np.isfinite(z_table) & (z_table > 0.0)
    depth[on_table] = z_table[on_table]
    rgb[on_table] = GREY
    axes = yaw_matrix(yaw)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            normal = sign * axes[:, axis]
            face_centre = np.asarray(centre) + 0.5 * size * normal
            facing = ray @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                z = (normal @ (face_centre - origin)) / facing
            local = z[..., None] * ray + origin - face_centre
            hit = (facing < 0.0) & (z > 0.0) & (z < depth)
            for other in ((axis + 1) % 3, (axis + 2) % 3):
                hit &= np.abs(local @ axes[:, other]) <= 0.5 * size
            depth[hit] = z[hit]
            rgb[hit] = np.asarray(color) * (0.45 + 0.55 * max(0.0, float(normal @ LIGHT)))
    return np.clip(rgb + 0.5, 0.0, 255.0).astype(np.uint8), depth.astype(np.float32)


def scene_camera(name: str, resolution: int) -> CameraModel:
    eye, target, up = SCENE_CAMERAS[name]
    return CameraModel.look_at(eye, target, resolution, resolution, FOVY, up)


def table_grid(rng: np.random.Generator, n: int = 5) -> list[tuple[np.ndarray, float]]:
    """Cube centres on the table over the workspace box (cube inside it), jittered, with random yaw."""
    low, high = np.add(scene.WORKSPACE.low[:2], CUBE / 2), np.subtract(scene.WORKSPACE.high[:2], CUBE / 2)
    cells = []
    for x in np.linspace(low[0], high[0], n):
        for y in np.linspace(low[1], high[1], n):
            jitter = rng.uniform(-0.01, 0.01, 2)
            xy = np.clip(np.add((x, y), jitter), low, high)
            cells.append((np.array([xy[0], xy[1], CUBE / 2]), float(rng.uniform(0.0, math.pi / 2))))
    return cells


@pytest.mark.parametrize("camera_name", sorted(SCENE_CAMERAS))
def test_centre_within_1cm_over_the_workspace(camera_name: str) -> None:
    camera = scene_camera(camera_name, 256)
    localizer = TargetLocalizer()
    errors = []
    for centre, yaw in table_grid(np.random.default_rng(sorted(SCENE_CAMERAS).index(camera_name))):
        rgb, depth = render(camera, centre, yaw)
        estimate = localizer.locate(rgb, depth, camera)
        assert estimate is not None, f"cube at {centre} not found"
        assert estimate.method == "top_face"
        errors.append(np.linalg.norm(estimate.position_world - centre))
    assert max(errors) < 0.01, f"worst error {max(errors) * 1000:.1f} mm"


def test_anti_aliased_edges_and_a_lifted_cube_stay_within_1cm() -> None:
    camera = scene_camera("front", 256)
    localizer = TargetLocalizer()
    rng = np.random.default_rng(7)
    for height in (CUBE / 2, 0.15, 0.4):
        for _ in range(4):
            centre = np.array([rng.uniform(0.35, 0.85), rng.uniform(-0.25, 0.25), height])
            rgb, depth = render(camera, centre, float(rng.uniform(0, math.pi)), supersample=3)
            estimate = localizer.locate(rgb, depth, camera)
            assert estimate is not None
            assert np.linalg.norm(estimate.position_world - centre) < 0.01


def test_wrist_camera_at_84px_within_1cm() -> None:
    """A camera looking down from 20..45 cm above the cube, as from the gripper, at observation size."""
    localizer = TargetLocalizer()
    rng = np.random.default_rng(3)
    for _ in range(12):
        centre = np.array([rng.uniform(0.35, 0.85), rng.uniform(-0.25, 0.25), CUBE / 2])
        eye = centre + np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(0.2, 0.45)])
        camera = CameraModel.look_at(eye, eye - (0.0, 0.0, 1.0), 84, 84, FOVY, up=(1.0, 0.0, 0.0))
        rgb, depth = render(camera, centre, float(rng.uniform(0, math.pi)))
        estimate = localizer.locate(rgb, depth, camera)
        assert estimate is not None
        assert np.linalg.norm(estimate.position_world - centre) < 0.01


def test_side_on_view_falls_back_to_the_surface_estimate() -> None:
    centre = np.array([0.6, 0.0, CUBE / 2])
    # Cameras level with the cube's top and below it: no top face visible.
    for height, yaw in ((CUBE, 0.0), (CUBE, 0.3), (0.03, 0.6)):
        camera = CameraModel.look_at((0.6, -0.6, height), (0.6, 0.0, CUBE / 2), 256, 256, FOVY)
        rgb, depth = render(camera, centre, yaw)
        estimate = TargetLocalizer().locate(rgb, depth, camera)
        assert estimate is not None
        assert estimate.method == "surface"
        assert np.linalg.norm(estimate.position_world - centre) < 0.01


def test_position_in_base_frame_follows_the_mount() -> None:
    camera = scene_camera("overhead", 128)
    centre = np.array([0.5, 0.1, CUBE / 2])
    estimate = TargetLocalizer().locate(*render(camera, centre), camera)
    assert estimate is not None
    np.testing.assert_allclose(
        estimate.position_base(), estimate.position_world - np.asarray(scene.BASE_POSITION), atol=1e-12
    )
    np.testing.assert_allclose(estimate.position_base((1.0, 2.0, 3.0)), estimate.position_world - (1, 2, 3))
    np.testing.assert_allclose(world_from_base()[:3, 3], scene.BASE_POSITION)
    np.testing.assert_allclose(estimate.position_in(np.eye(4)), estimate.position_world)


def test_pixel_area_and_confidence_describe_the_region() -> None:
    camera = scene_camera("front", 256)
    centre = np.array([0.6, 0.05, CUBE / 2])
    rgb, depth = render(camera, centre)
    estimate = TargetLocalizer().locate(rgb, depth, camera)
    assert estimate is not None
    np.testing.assert_allclose(estimate.pixel, camera.project(centre)[0], atol=3.0)
    assert estimate.area_px == np.count_nonzero((rgb[..., 0] > 80) & (rgb[..., 1] < 40))
    assert estimate.confidence == pytest.approx(1.0)
    # Paint over half of the cube (an occluding finger): still found, with lower confidence.
    occluded = rgb.copy()
    rows, cols = np.nonzero((rgb[..., 0] > 80) & (rgb[..., 1] < 40))
    occluded[rows[cols < np.median(cols)], cols[cols < np.median(cols)]] = (40, 40, 45)
    partial = TargetLocalizer().locate(occluded, depth, camera)
    assert partial is not None
    assert partial.confidence < 0.9


def test_largest_region_wins_over_a_small_red_speck() -> None:
    camera = scene_camera("front", 256)
    centre = np.array([0.45, -0.1, CUBE / 2])
    rgb, depth = render(camera, centre)
    rgb[5:7, 5:7] = RED
    estimate = TargetLocalizer().locate(rgb, depth, camera)
    assert estimate is not None
    assert np.linalg.norm(estimate.position_world - centre) < 0.01


def test_target_colour_is_configurable_and_orange_is_not_red() -> None:
    camera = scene_camera("side", 256)
    centre = np.array([0.7, 0.1, CUBE / 2])
    green = render(camera, centre, color=(30, 200, 40))
    assert TargetLocalizer().locate(*green, camera) is None
    estimate = TargetLocalizer(TargetConfig.for_color((30, 200, 40))).locate(*green, camera)
    assert estimate is not None
    assert np.linalg.norm(estimate.position_world - centre) < 0.01
    detection = TargetLocalizer().detect(*render(camera, centre, color=ORANGE), camera)
    assert detection.estimate is None
    assert "no pixel has the target colour" in detection.reason


def test_bgr_frames_give_the_same_estimate() -> None:
    camera = scene_camera("front", 128)
    rgb, depth = render(camera, np.array([0.6, 0.0, CUBE / 2]))
    from_rgb = TargetLocalizer().locate(rgb, depth, camera)
    from_bgr = TargetLocalizer(TargetConfig(color_order="bgr")).locate(rgb[..., ::-1], depth, camera)
    assert from_rgb is not None and from_bgr is not None
    np.testing.assert_array_equal(from_rgb.position_world, from_bgr.position_world)


def test_misses_return_none_with_a_reason_instead_of_raising() -> None:
    camera = scene_camera("front", 128)
    localizer = TargetLocalizer()
    rgb, depth = render(camera, np.array([0.6, 0.0, CUBE / 2]))

    empty = localizer.detect(np.full_like(rgb, 128), depth, camera)
    assert not empty.found
    assert "no pixel has the target colour" in empty.reason

    speck = np.full_like(rgb, 128)
    speck[60, 60] = RED
    tiny = localizer.detect(speck, depth, camera)
    assert tiny.estimate is None
    assert "fewer than min_area_px" in tiny.reason

    blind = localizer.detect(rgb, np.full_like(depth, np.nan), camera)
    assert blind.estimate is None
    assert "depth reading" in blind.reason
    assert localizer.locate(rgb, np.zeros_like(depth), camera) is None

    off_table = localizer.detect(*render(camera, np.array([5.0, 5.0, CUBE / 2])), camera)
    assert off_table.estimate is None and off_table.reason
    assert off_table.mask.shape == rgb.shape[:2]


def test_bad_inputs_raise_perception_errors() -> None:
    camera = scene_camera("front", 128)
    rgb, depth = render(camera, np.array([0.6, 0.0, CUBE / 2]))
    localizer = TargetLocalizer()
    with pytest.raises(PerceptionError, match=r"camera.scaled\(64, 64\)"):
        localizer.locate(rgb[::2, ::2], depth[::2, ::2], camera)
    with pytest.raises(PerceptionError, match="uint8"):
        localizer.locate(rgb.astype(np.float32), depth, camera)
    with pytest.raises(PerceptionError, match="float metres"):
        localizer.locate(rgb, (depth * 1000).astype(np.uint16), camera)
    with pytest.raises(PerceptionError, match="pass matching frames"):
        localizer.locate(rgb, depth[:-1], camera)


def test_scaled_camera_localises_a_resized_frame() -> None:
    camera = scene_camera("overhead", 256)
    centre = np.array([0.4, 0.2, CUBE / 2])
    rgb, depth = render(camera.scaled(512, 512), centre)
    # Every second sample, as a camera binning its sensor (half a fine pixel off the coarse centres).
    estimate = TargetLocalizer().locate(rgb[::2, ::2], depth[::2, ::2], camera)
    assert estimate is not None
    assert np.linalg.norm(estimate.position_world - centre) < 0.01


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hue_ranges": ()}, "empty"),
        ({"hue_ranges": ((170, 190),)}, "split a range"),
        ({"saturation_min": 300}, "0..255"),
        ({"object_size": 0.0}, "positive edge"),
        ({"top_face_tolerance": -1.0}, ">= 0"),
        ({"min_area_px": 0}, "at least 1"),
    ],
)
def test_bad_target_config_is_refused(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(PerceptionError, match=message):
        TargetConfig(**kwargs)  # type: ignore[arg-type]


def test_for_color_wraps_red_and_refuses_grey() -> None:
    assert TargetConfig.for_color((255, 0, 0), hue_width=5).hue_ranges == ((0, 5), (175, 179))
    assert TargetConfig.for_color((30, 200, 40), hue_width=5).hue_ranges == ((57, 67),)
    with pytest.raises(PerceptionError, match="nearly grey"):
        TargetConfig.for_color(GREY)


def test_a_camera_that_is_not_a_perception_camera_model_is_refused_with_what_to_pass() -> None:
    from stack.sim_dart.camera import CameraModel as SimCameraModel

    camera = scene_camera("front", 64)
    rgb, depth = render(camera, np.array([0.6, 0.0, CUBE / 2]))
    c = camera
    sim_camera = SimCameraModel(c.width, c.height, c.fx, c.fy, c.cx, c.cy, 0.05, 5.0, c.world_from_camera)
    with pytest.raises(
        PerceptionError,
        match=r"camera must be a stack\.perception\.CameraModel, got stack\.sim_dart\.camera\.CameraModel; "
        r"build one .*CameraModel\(c\.width, c\.height, c\.fx, c\.fy, c\.cx, c\.cy, c\.world_from_camera\)",
    ):
        TargetLocalizer().detect(rgb, depth, sim_camera)  # type: ignore[arg-type]
    # What the message says to build works.
    rebuilt = CameraModel(c.width, c.height, c.fx, c.fy, c.cx, c.cy, sim_camera.world_from_camera)
    assert TargetLocalizer().detect(rgb, depth, rebuilt).estimate is not None
