"""The pinhole camera: projection against OpenCV, round trips, construction helpers, bad inputs."""

import math

import cv2
import numpy as np
import pytest

from stack.perception import OPENCV_FROM_OPENGL, CameraModel, PerceptionError

FOVY = math.radians(60.0)


@pytest.fixture
def camera() -> CameraModel:
    return CameraModel.look_at((1.6, 0.3, 1.0), (0.6, 0.0, 0.0), 320, 240, FOVY)


def points_in_view(rng: np.random.Generator, n: int = 50) -> np.ndarray:
    return np.column_stack((rng.uniform(0.3, 0.9, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.0, 0.6, n)))


def test_project_matches_opencv_project_points(camera: CameraModel) -> None:
    points = points_in_view(np.random.default_rng(0))
    cam_from_world = camera.camera_from_world
    rvec, _ = cv2.Rodrigues(cam_from_world[:3, :3])
    expected, _ = cv2.projectPoints(points, rvec, cam_from_world[:3, 3], camera.intrinsic_matrix, None)
    np.testing.assert_allclose(camera.project(points), expected[:, 0, :], atol=1e-6)


def test_deproject_inverts_project(camera: CameraModel) -> None:
    points = points_in_view(np.random.default_rng(1))
    uv, z = camera.project_with_depth(points)
    assert np.all(z > 0.0)
    np.testing.assert_allclose(camera.deproject(uv[:, 0], uv[:, 1], z), points, atol=1e-9)


def test_deproject_of_a_scalar_pixel_gives_one_point(camera: CameraModel) -> None:
    point = camera.deproject(camera.cx, camera.cy, 1.5)
    assert point.shape == (3,)
    np.testing.assert_allclose(point, camera.position + 1.5 * camera.world_from_camera[:3, 2], atol=1e-12)


def test_look_at_centres_the_target_with_up_at_the_image_top() -> None:
    camera = CameraModel.look_at((1.5, 0.2, 0.9), (0.6, 0.0, 0.1), 84, 84, FOVY)
    np.testing.assert_allclose(camera.project((0.6, 0.0, 0.1))[0], (41.5, 41.5), atol=1e-9)
    above, below = camera.project([(0.6, 0.0, 0.3), (0.6, 0.0, -0.1)])
    assert above[1] < 41.5 < below[1]
    # Rotation is proper (right-handed) and the camera x axis is horizontal.
    rotation = camera.world_from_camera[:3, :3]
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    assert rotation[2, 0] == pytest.approx(0.0, abs=1e-12)


def test_from_fov_focal_length() -> None:
    camera = CameraModel.from_fov(640, 480, FOVY, np.eye(4))
    assert camera.fy == pytest.approx(240.0 / math.tan(FOVY / 2))
    assert (camera.cx, camera.cy) == (319.5, 239.5)


def test_points_behind_the_camera_project_to_nan(camera: CameraModel) -> None:
    behind = camera.position - camera.world_from_camera[:3, 2]
    assert np.all(np.isnan(camera.project(behind)))


def test_scaled_camera_sees_the_same_scene_at_the_new_resolution(camera: CameraModel) -> None:
    points = points_in_view(np.random.default_rng(2))
    small = camera.scaled(84, 63)
    sx, sy = 84 / camera.width, 63 / camera.height
    uv, uv_small = camera.project(points), small.project(points)
    # Pixel edges scale: (u + 0.5) maps to (u + 0.5) * sx.
    np.testing.assert_allclose(uv_small[:, 0] + 0.5, (uv[:, 0] + 0.5) * sx, atol=1e-9)
    np.testing.assert_allclose(uv_small[:, 1] + 0.5, (uv[:, 1] + 0.5) * sy, atol=1e-9)
    # The full frame still spans the full image: the centre stays the centre.
    assert (small.cx, small.cy) == pytest.approx((41.5, 31.0))


def test_from_opengl_flips_y_and_z() -> None:
    # An OpenGL camera at (0, 0, 2) looking down -z with y up is an OpenCV camera looking down with y down.
    gl_pose = np.eye(4)
    gl_pose[2, 3] = 2.0
    camera = CameraModel.from_opengl(100, 80, FOVY, gl_pose)
    np.testing.assert_allclose(camera.world_from_camera, gl_pose @ OPENCV_FROM_OPENGL)
    np.testing.assert_allclose(camera.project((0.0, 0.0, 0.0))[0], (49.5, 39.5))
    u, v = camera.project((0.0, 0.3, 0.0))[0]
    assert v < 39.5, "world +y is up in the OpenGL image, so it must land above the centre row"
    assert u == pytest.approx(49.5)


def test_rays_are_unit_and_point_through_deprojected_points(camera: CameraModel) -> None:
    u, v = np.array([0.0, 100.0, 319.0]), np.array([0.0, 120.0, 239.0])
    rays = camera.rays(u, v)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    offsets = camera.deproject(u, v, np.full(3, 2.0)) - camera.position
    np.testing.assert_allclose(offsets / np.linalg.norm(offsets, axis=1, keepdims=True), rays, atol=1e-12)


def test_with_pose_keeps_intrinsics(camera: CameraModel) -> None:
    moved = camera.with_pose(np.eye(4))
    assert (moved.fx, moved.cy, moved.width) == (camera.fx, camera.cy, camera.width)
    np.testing.assert_allclose(moved.position, 0.0)


def test_pose_is_read_only(camera: CameraModel) -> None:
    with pytest.raises(ValueError):
        camera.world_from_camera[0, 3] = 5.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"fx": float("nan")}, "fx must be a finite number"),
        ({"fy": -10.0}, "focal lengths must be positive"),
        ({"width": 0}, "width and height must be positive"),
        ({"height": 2.5}, "width and height must be positive"),
        ({"world_from_camera": np.eye(3)}, "4x4"),
        ({"world_from_camera": np.diag([1.0, 1.0, 2.0, 1.0])}, "not a rigid transform"),
        ({"world_from_camera": OPENCV_FROM_OPENGL @ np.diag([1.0, 1.0, -1.0, 1.0])}, "from_opengl"),
        ({"world_from_camera": np.full((4, 4), np.nan)}, "NaN"),
    ],
)
def test_bad_camera_parameters_are_refused(kwargs: dict[str, object], message: str) -> None:
    params: dict[str, object] = {
        "width": 84,
        "height": 84,
        "fx": 70.0,
        "fy": 70.0,
        "cx": 41.5,
        "cy": 41.5,
        "world_from_camera": np.eye(4),
    }
    params.update(kwargs)
    with pytest.raises(PerceptionError, match=message):
        CameraModel(**params)  # type: ignore[arg-type]


def test_bad_points_and_depths_are_refused(camera: CameraModel) -> None:
    with pytest.raises(PerceptionError, match=r"shape \(n, 3\)"):
        camera.project(np.zeros((4, 2)))
    with pytest.raises(PerceptionError, match="NaN"):
        camera.project((0.5, np.nan, 0.0))
    with pytest.raises(PerceptionError, match="depth must be finite and > 0"):
        camera.deproject([10.0, 20.0], [10.0, 20.0], [1.0, 0.0])
    with pytest.raises(PerceptionError, match="fovy must lie in"):
        CameraModel.from_fov(84, 84, 60.0, np.eye(4))
    with pytest.raises(PerceptionError, match="parallel to up"):
        CameraModel.look_at((0.6, 0.0, 1.0), (0.6, 0.0, 0.0), 84, 84, FOVY)
