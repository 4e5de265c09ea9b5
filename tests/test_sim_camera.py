import math
import subprocess
import sys

import numpy as np
import pytest

from stack.sim_dart.camera import CameraModel, look_at
from stack.sim_dart.exceptions import SimConfigError


@pytest.fixture
def camera() -> CameraModel:
    return CameraModel.from_fov(
        84, 64, math.radians(40.0), look_at((1.0, -1.0, 1.0), (0.5, 0.0, 0.1)), 0.05, 5.0
    )


def test_look_at_is_a_rigid_opencv_frame_looking_at_the_target() -> None:
    pose = look_at((2.0, 0.0, 1.0), (0.0, 0.0, 1.0))
    rotation = pose[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[:, 2], (-1.0, 0.0, 0.0), atol=1e-12)  # z forward, towards the target
    np.testing.assert_allclose(rotation[:, 1], (0.0, 0.0, -1.0), atol=1e-12)  # y down: image top is world up
    np.testing.assert_allclose(rotation[:, 0], (0.0, 1.0, 0.0), atol=1e-12)  # x right


def test_a_point_above_the_target_projects_above_the_image_centre() -> None:
    camera = CameraModel.from_fov(84, 84, math.radians(40.0), look_at((2.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    (u, v), (u_up, v_up) = camera.project([[0.0, 0.0, 0.0], [0.0, 0.0, 0.2]])
    assert (u, v) == pytest.approx(((84 - 1) / 2, (84 - 1) / 2))
    assert v_up < v - 5 and u_up == pytest.approx(u)


def test_project_then_deproject_round_trips(camera: CameraModel) -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform((0.2, -0.3, 0.0), (0.9, 0.3, 0.6), (50, 3))
    uv, depth = camera.project_with_depth(points)
    np.testing.assert_allclose(camera.deproject(uv[:, 0], uv[:, 1], depth), points, atol=1e-9)
    np.testing.assert_allclose(depth, camera.to_camera(points)[:, 2])


def test_points_behind_the_camera_project_to_nan(camera: CameraModel) -> None:
    behind = camera.position - 0.5 * camera.world_from_camera[:3, 2]
    assert np.all(np.isnan(camera.project(behind)))


def test_scaled_camera_keeps_the_view(camera: CameraModel) -> None:
    points = np.array([[0.5, 0.0, 0.1], [0.7, 0.2, 0.3]])
    big = camera.scaled(168, 128)
    # A pixel edge at 0 maps to 0 and the far edge to the new size.
    np.testing.assert_allclose(
        (big.project(points) + 0.5) / (168, 128), (camera.project(points) + 0.5) / (84, 64)
    )


def test_gl_projection_maps_pinhole_pixels_onto_the_viewport(camera: CameraModel) -> None:
    points = np.array([[0.5, 0.0, 0.1], [0.6, -0.2, 0.3], [0.4, 0.25, 0.0]])
    eye = camera.gl_view() @ np.column_stack((points, np.ones(3))).T
    clip = camera.gl_projection() @ eye
    ndc = clip[:3] / clip[3]
    # Window x runs left to right, window y bottom to top; pixel centres at half-integers.
    u = (ndc[0] + 1) / 2 * camera.width - 0.5
    v = camera.height - (ndc[1] + 1) / 2 * camera.height - 0.5
    np.testing.assert_allclose(np.column_stack((u, v)), camera.project(points), atol=1e-9)
    # The z-buffer spans near..far.
    near, far = camera.near, camera.far
    depth_clip = camera.gl_projection() @ np.array([[0, 0], [0, 0], [-near, -far], [1, 1]])
    np.testing.assert_allclose(depth_clip[2] / depth_clip[3], (-1.0, 1.0), atol=1e-12)


def test_deproject_image_gives_one_point_per_pixel(camera: CameraModel) -> None:
    depth = np.full((camera.height, camera.width), 2.0, dtype=np.float32)
    points = camera.deproject_image(depth)
    assert points.shape == (64, 84, 3)
    np.testing.assert_allclose(camera.to_camera(points.reshape(-1, 3))[:, 2], 2.0, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"near": 0.0}, "near"),
        ({"near": 2.0, "far": 1.0}, "near"),
        ({"fx": -1.0}, "focal"),
        ({"world_from_camera": np.diag([1.0, 1.0, -1.0, 1.0])}, "rigid"),
        ({"world_from_camera": np.full((4, 4), np.nan)}, "rigid"),
    ],
)
def test_bad_camera_parameters_are_refused(kwargs: dict, match: str) -> None:
    values = {
        "width": 84,
        "height": 84,
        "fx": 80.0,
        "fy": 80.0,
        "cx": 41.5,
        "cy": 41.5,
        "near": 0.05,
        "far": 5.0,
        "world_from_camera": np.eye(4),
    } | kwargs
    with pytest.raises(SimConfigError, match=match):
        CameraModel(**values)


def test_look_at_refuses_a_degenerate_view() -> None:
    with pytest.raises(SimConfigError, match="parallel"):
        look_at((0, 0, 1), (0, 0, 0))
    with pytest.raises(SimConfigError, match="apart"):
        look_at((0, 0, 1), (0, 0, 1))


def test_camera_module_imports_without_dart_or_opengl() -> None:
    code = "import sys, stack.sim_dart.camera; print('dartpy' in sys.modules, 'OpenGL' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_moved_to_keeps_the_intrinsics_and_takes_a_read_only_copy_of_the_pose(camera: CameraModel) -> None:
    pose = look_at((0.3, 0.2, 0.9), (0.6, 0.0, 0.0))
    moved = camera.moved_to(pose)
    checked = camera.with_pose(pose)
    assert (moved.width, moved.height, moved.fx, moved.fy, moved.cx, moved.cy, moved.near, moved.far) == (
        checked.width,
        checked.height,
        checked.fx,
        checked.fy,
        checked.cx,
        checked.cy,
        checked.near,
        checked.far,
    )
    np.testing.assert_array_equal(moved.gl_view(), checked.gl_view())
    np.testing.assert_array_equal(moved.gl_projection(), camera.gl_projection())
    pose[0, 3] = 5.0
    assert moved.world_from_camera[0, 3] == 0.3 and not moved.world_from_camera.flags.writeable
    with pytest.raises(SimConfigError, match="shape"):
        camera.moved_to(np.eye(3))
