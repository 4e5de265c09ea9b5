import math
from pathlib import Path

import dartpy as dart
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from stack.drivers.interface import JointCommand
from stack.robot.urdf import TCP_OFFSET, wrist_camera_pose
from stack.sim_dart.camera import CameraModel, look_at
from stack.sim_dart.config import LightConfig, RandomizationConfig, RendererConfig, SimConfig
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.exceptions import RendererError
from stack.sim_dart.gl_context import GLContext
from stack.sim_dart.reach import TcpIk, down_rotation
from stack.sim_dart.renderer import Renderer

HALF = 0.02  # half the default cube's edge [m]


@pytest.fixture(scope="module")
def driver():
    with SimDriver(seed=1) as sim:
        sim.activate()
        yield sim


def object_pixels(driver: SimDriver, camera: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The object's visible pixels (mask), and the frame's rgb and depth."""
    rgb, depth = driver.render(camera)
    pose = driver.object_pose()
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    driver.world.place_object(10.0, 10.0)  # out of every view
    _, empty = driver.render(camera)
    driver.world.place_object(pose[0, 3], pose[1, 3], yaw)
    return np.abs(depth - empty) > 1e-4, rgb, depth


def centroid(mask: np.ndarray) -> np.ndarray:
    rows, columns = np.nonzero(mask)
    return np.array([columns.mean(), rows.mean()])


def outline_centroid(camera: CameraModel, pose: np.ndarray) -> np.ndarray:
    """Area centroid [px] of a cube's exact outline: the convex hull of its projected corners."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    uv = camera.project(corners @ pose[:3, :3].T + pose[:3, 3])
    polygon = uv[ConvexHull(uv).vertices]
    following = np.roll(polygon, -1, axis=0)
    cross = polygon[:, 0] * following[:, 1] - following[:, 0] * polygon[:, 1]
    return ((polygon + following) * cross[:, None]).sum(axis=0) / (3.0 * cross.sum())


@pytest.mark.parametrize("x", [0.35, 0.6, 0.8])
@pytest.mark.parametrize("y", [-0.25, 0.0, 0.25])
def test_the_cube_appears_where_the_scene_camera_projects_it(driver: SimDriver, x: float, y: float) -> None:
    driver.world.place_object(x, y)
    mask, rgb, depth = object_pixels(driver, "scene")
    camera = driver.camera("scene")
    assert (camera.width, camera.height) == (84, 84) and rgb.shape == (84, 84, 3)
    assert mask.sum() >= 6, "a 4 cm cube is several pixels wide"
    expected = camera.project(driver.object_pose()[:3, 3])[0]
    assert np.linalg.norm(centroid(mask) - expected) < 1.0
    # Its pixels are red.
    red = rgb[mask].astype(int)
    assert np.all(red[:, 0] > 2 * red[:, 1])
    # Depth at its pixels puts them on its surface.
    v, u = np.nonzero(mask)
    points = camera.deproject(u, v, depth[mask])
    local = (points - driver.object_pose()[:3, 3]) @ driver.object_pose()[:3, :3]
    np.testing.assert_allclose(np.abs(local).max(axis=1), HALF, atol=1e-3)


def test_the_wrist_camera_sees_the_cube_on_its_optical_axis(driver: SimDriver) -> None:
    driver.reset(seed=4)
    cube = driver.object_pose()[:3, 3]
    rotation = down_rotation(math.pi / 2)
    # Flange placed so that the cube's centre lies on the camera's optical axis, 20 cm away.
    flange_camera = wrist_camera_pose()
    axis = rotation @ flange_camera[:3, 2]
    flange = cube - 0.2 * axis - rotation @ flange_camera[:3, 3]
    tcp = flange + rotation @ np.array([0.0, 0.0, TCP_OFFSET])
    solution = TcpIk().solve(tcp, rotation, driver.read_state().positions)
    assert solution.converged
    driver.world.reset(positions=solution.positions, object_xy_yaw=(cube[0], cube[1], 0.0))
    mask, _, depth = object_pixels(driver, "wrist")
    camera = driver.camera("wrist")
    np.testing.assert_allclose(camera.world_from_camera, driver.world.wrist_camera_pose())
    np.testing.assert_allclose(camera.world_from_camera[:3, 3], cube - 0.2 * axis, atol=1e-4)
    assert mask.sum() > 25  # 4 cm at 20 cm through the 115° lens
    assert np.linalg.norm(centroid(mask) - camera.project(cube)[0]) < 1.5
    assert np.linalg.norm(camera.project(cube)[0] - (camera.cx, camera.cy)) < 0.5  # on the axis
    # Every cube pixel deprojects onto the cube's surface.
    v, u = np.nonzero(mask)
    points = camera.deproject(u, v, depth[mask])
    local = (points - driver.object_pose()[:3, 3]) @ driver.object_pose()[:3, :3]
    np.testing.assert_allclose(np.abs(local).max(axis=1), HALF, atol=1.5e-3)


def test_the_same_seed_gives_the_same_image_and_another_seed_another() -> None:
    config = SimConfig(randomization=RandomizationConfig.all_on())
    frames = []
    for seed in (11, 11, 12):
        with SimDriver(config=config, seed=seed) as sim:
            frames.append(sim.render("scene"))
    (rgb_a, depth_a), (rgb_b, depth_b), (rgb_c, _) = frames
    np.testing.assert_array_equal(rgb_a, rgb_b)
    np.testing.assert_array_equal(depth_a, depth_b)
    assert np.abs(rgb_a.astype(int) - rgb_c).mean() > 1.0


def test_the_image_follows_the_arm(driver: SimDriver) -> None:
    driver.reset(seed=2)
    before, _ = driver.render("scene")
    q = driver.read_state().positions
    driver.send(JointCommand(q + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0]), 1.0))
    for _ in range(20):
        driver.step()
    after, _ = driver.render("scene")
    assert np.mean(np.any(before != after, axis=-1)) > 0.01


def test_every_frame_is_its_own_array(driver: SimDriver) -> None:
    driver.reset(seed=2)
    rgb, depth = driver.render("scene")
    kept_rgb, kept_depth = rgb.copy(), depth.copy()
    driver.world.place_object(10.0, 10.0)  # out of view: the next frame differs
    other_rgb, other_depth = driver.render("scene")
    driver.reset(seed=2)
    assert rgb.flags.c_contiguous and depth.flags.c_contiguous
    assert not np.shares_memory(rgb, other_rgb) and not np.shares_memory(depth, other_depth)
    np.testing.assert_array_equal(rgb, kept_rgb)
    np.testing.assert_array_equal(depth, kept_depth)
    assert np.any(other_depth != depth)


def test_the_draw_order_and_the_shared_draws_leave_every_frame_as_it_was(driver: SimDriver) -> None:
    world = driver.world
    plain = Renderer([world.arm, world.scene, world.object], RendererConfig(draw_first=()))
    names = [body.getName() for body in driver.renderer.bodies]
    assert names.index("table") < names.index("floor") < names.index("pedestal")
    # The table and the floor, static boxes at the world origin one after the other, share a draw;
    # in the plain order the pedestal, lit per fragment, comes between them.
    assert len(driver.renderer._draws) == len(plain.bodies) - 1
    assert len(plain._draws) == len(plain.bodies)
    rng = np.random.default_rng(3)
    q = world.joint_positions()
    try:
        for _ in range(4):
            driver.send(JointCommand(q + rng.uniform(-0.15, 0.15, 6), float(rng.uniform())))
            driver.step()
            for camera in ("wrist", "scene"):
                model = driver.camera(camera)
                for got, want in zip(driver.renderer.render(model), plain.render(model), strict=True):
                    np.testing.assert_array_equal(got, want)
    finally:
        plain.close()
        driver.send(JointCommand(q, 1.0))


def test_lighting_boxes_once_per_triangle_leaves_every_frame_as_it_was() -> None:
    """Per-triangle light on the boxes against per-fragment light everywhere, lights and poses varied."""
    config = SimConfig(randomization=RandomizationConfig(light=True, colors=True))
    with SimDriver(config=config, seed=5) as sim:
        sim.activate()
        world = sim.world
        per_fragment = Renderer([world.arm, world.scene, world.object], RendererConfig(facet_lighting=False))
        rng = np.random.default_rng(5)
        q = world.joint_positions()
        try:
            for seed in range(3):
                sim.reset(seed=seed)  # a new light and new colours
                per_fragment.refresh_colors()
                per_fragment.set_light(sim.renderer.light)
                for _ in range(3):
                    sim.send(JointCommand(q + rng.uniform(-0.2, 0.2, 6), float(rng.uniform())))
                    sim.step()
                    for camera in ("wrist", "scene"):
                        model = sim.camera(camera)
                        frames = zip(sim.renderer.render(model), per_fragment.render(model), strict=True)
                        for got, want in frames:
                            np.testing.assert_array_equal(got, want)
        finally:
            per_fragment.close()
        programs = {id(draw[0]) for draw in sim.renderer._draws}
        assert len(programs) == 2 and len({id(draw[0]) for draw in per_fragment._draws}) == 1


def test_renderers_in_one_process_take_turns_with_their_own_contexts() -> None:
    """Each renderer makes its own GL context current; interleaved frames match each one's own."""
    with SimDriver(seed=3) as first, SimDriver(seed=4) as second:
        alone = [first.render("scene"), second.render("scene")]
        for _ in range(2):
            interleaved = [first.render("scene"), second.render("scene")]
            for (rgb, depth), (rgb_alone, depth_alone) in zip(interleaved, alone, strict=True):
                np.testing.assert_array_equal(rgb, rgb_alone)
                np.testing.assert_array_equal(depth, depth_alone)
        assert np.any(alone[0][1] != alone[1][1]), "the two episodes place the cube apart"
    # A renderer made after others were closed draws as well.
    with SimDriver(seed=3) as again:
        rgb, depth = again.render("scene")
    np.testing.assert_array_equal(rgb, alone[0][0])
    np.testing.assert_array_equal(depth, alone[0][1])


def shape_skeleton(name: str, shape: dart.dynamics.Shape, x: float, color=(0.2, 0.6, 0.9, 1.0)):
    skeleton = dart.dynamics.Skeleton(name)
    joint, body = skeleton.createWeldJointAndBodyNodePair()
    offset = np.eye(4)
    offset[0, 3] = x
    joint.setTransformFromParentBodyNode(dart.math.Isometry3(offset))
    node = body.createShapeNode(shape)
    node.setName(f"{name}_shape")
    node.createVisualAspect().setRGBA(np.asarray(color, dtype=float))
    return skeleton


MESH_OBJ = """v -1 -1 -1
v 1 -1 -1
v 1 1 -1
v -1 1 -1
v -1 -1 1
v 1 -1 1
v 1 1 1
v -1 1 1
f 1 4 3 2
f 5 6 7 8
f 1 2 6 5
f 2 3 7 6
f 3 4 8 7
f 4 1 5 8
"""


def mesh_skeleton(tmp_path: Path, x: float):
    (tmp_path / "block.obj").write_text(MESH_OBJ)
    urdf = f"""<robot name="meshed"><link name="world"/>
      <link name="block"><visual><geometry><mesh filename="{tmp_path / "block.obj"}" scale="0.1 0.1 0.1"/>
      </geometry><material name="blue"><color rgba="0.2 0.6 0.9 1"/></material></visual></link>
      <joint name="fix" type="fixed"><parent link="world"/><child link="block"/>
      <origin xyz="{x} 0 0"/></joint></robot>"""
    (tmp_path / "meshed.urdf").write_text(urdf)
    return dart.utils.DartLoader().parseSkeleton(str(tmp_path / "meshed.urdf"))


@pytest.fixture(scope="module")
def shapes_renderer(tmp_path_factory):
    """One renderer over one of each shape, 1 m apart along x."""
    skeletons = [
        shape_skeleton("box", dart.dynamics.BoxShape(np.array([0.2, 0.1, 0.1])), 0.0),
        shape_skeleton("sphere", dart.dynamics.SphereShape(0.1), 1.0),
        shape_skeleton("cylinder", dart.dynamics.CylinderShape(0.1, 0.2), 2.0),
        shape_skeleton("capsule", dart.dynamics.CapsuleShape(0.1, 0.2), 3.0),
        shape_skeleton("ellipsoid", dart.dynamics.EllipsoidShape(np.array([0.2, 0.1, 0.2])), 4.0),
        shape_skeleton("cone", dart.dynamics.ConeShape(0.1, 0.2), 5.0),
        mesh_skeleton(tmp_path_factory.mktemp("mesh"), 6.0),
    ]
    renderer = Renderer(skeletons, RendererConfig(segments=48))
    yield renderer, skeletons
    renderer.close()


def top_view(x: float, size: int = 128) -> CameraModel:
    pose = look_at((x, 0.0, 1.0), (x, 0.0, 0.0), up=(1.0, 0.0, 0.0))
    return CameraModel.from_fov(size, size, math.radians(30.0), pose, 0.05, 5.0)


# (x of the shape, distance of its silhouette from the camera [m], silhouette area [m^2])
SILHOUETTES = {
    "box": (0.0, 0.95, 0.2 * 0.1),
    "sphere": (1.0, None, math.pi * 0.1**2),
    "cylinder": (2.0, 0.9, math.pi * 0.1**2),
    "capsule": (3.0, None, math.pi * 0.1**2),
    "ellipsoid": (4.0, 1.0, math.pi * 0.1 * 0.05),
    "cone": (5.0, 1.1, math.pi * 0.1**2),  # apex up: the base is the outline
    "mesh": (6.0, 0.9, 0.2 * 0.2),
}


@pytest.mark.parametrize("name", sorted(SILHOUETTES))
def test_every_shape_type_draws_with_its_size(shapes_renderer, name: str) -> None:
    renderer, _ = shapes_renderer
    x, distance, area = SILHOUETTES[name]
    camera = top_view(x)
    rgb, depth = renderer.render(camera)
    mask = depth < camera.far
    if distance is None:  # a sphere's outline: the cone of tangents from the eye
        centre = 1.0 if name == "sphere" else 0.9  # the capsule's upper hemisphere is centred at z = 0.1
        expected = math.pi * (camera.fx * 0.1 / math.sqrt(centre**2 - 0.1**2)) ** 2
    else:
        expected = area * (camera.fx / distance) ** 2
    assert mask.sum() == pytest.approx(expected, rel=0.05)
    # Centred under the camera, and coloured.
    assert np.linalg.norm(centroid(mask) - (camera.cx, camera.cy)) < 0.5
    assert np.all(rgb[mask][:, 2] > rgb[mask][:, 0])


def test_light_from_above_and_below(shapes_renderer) -> None:
    renderer, _ = shapes_renderer
    camera = top_view(0.0)
    albedo = 0.6  # the box's green
    centre = (int(camera.cy), int(camera.cx))
    try:
        renderer.set_light(LightConfig(direction=(0.0, 0.0, -1.0), intensity=0.5, ambient=0.3))
        lit = renderer.render(camera)[0][centre]
        renderer.set_light(LightConfig(direction=(0.0, 0.0, 1.0), intensity=0.5, ambient=0.3))
        unlit = renderer.render(camera)[0][centre]
    finally:
        renderer.set_light(renderer.config.light)
    assert lit[1] == pytest.approx(255 * albedo * 0.8, abs=1.5)
    assert unlit[1] == pytest.approx(255 * albedo * 0.3, abs=1.5)


def test_colour_changes_show_after_refresh(shapes_renderer) -> None:
    renderer, skeletons = shapes_renderer
    camera = top_view(1.0)
    node = skeletons[1].getBodyNode(0).getShapeNode(0)
    centre = (int(camera.cy), int(camera.cx))
    before = renderer.render(camera)[0][centre]
    try:
        node.getVisualAspect().setRGBA(np.array([0.9, 0.1, 0.1, 1.0]))
        renderer.refresh_colors()
        after = renderer.render(camera)[0][centre]
    finally:
        node.getVisualAspect().setRGBA(np.array([0.2, 0.6, 0.9, 1.0]))
        renderer.refresh_colors()
    assert before[2] > before[0] and after[0] > 3 * after[2]


def test_empty_pixels_hold_the_background_and_far_depth(shapes_renderer) -> None:
    renderer, _ = shapes_renderer
    camera = CameraModel.from_fov(200, 100, math.radians(20.0), look_at((0, 3, 1), (0, 10, 1)), 0.05, 4.0)
    rgb, depth = renderer.render(camera)
    assert rgb.shape == (100, 200, 3) and rgb.dtype == np.uint8
    assert depth.shape == (100, 200) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, np.float32(4.0))
    background = np.round(np.asarray(renderer.config.background[:3]) * 255)
    np.testing.assert_allclose(rgb.reshape(-1, 3), np.tile(background, (200 * 100, 1)), atol=1)


def test_a_shape_the_renderer_cannot_draw_is_named() -> None:
    skeleton = shape_skeleton("odd", dart.dynamics.PlaneShape(np.array([0.0, 0.0, 1.0]), 0.0), 0.0)
    with pytest.raises(RendererError, match=r"odd_shape.*PlaneShape"):
        Renderer([skeleton])


def test_a_renderer_that_fails_to_build_releases_its_context(monkeypatch: pytest.MonkeyPatch) -> None:
    from stack.sim_dart import renderer as renderer_module

    created = []
    create_context = renderer_module.create_context

    def recording_create_context(backend: str | None = None) -> GLContext:
        created.append(create_context(backend))
        return created[-1]

    monkeypatch.setattr(renderer_module, "create_context", recording_create_context)
    for _ in range(2):
        with pytest.raises(RendererError, match="no visual shapes"):
            Renderer([dart.dynamics.Skeleton("empty")])
    assert len(created) == 2
    assert all(context.closed for context in created), "a failed build leaked its GL context"


def test_drawing_after_close_says_the_renderer_is_closed() -> None:
    skeleton = shape_skeleton("block", dart.dynamics.BoxShape(np.full(3, 0.1)), 0.0)
    renderer = Renderer([skeleton])
    camera = CameraModel.from_fov(32, 32, 0.8, look_at((0.0, -1.0, 0.5), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)))
    assert renderer.render(camera)[0].shape == (32, 32, 3)
    renderer.close()
    renderer.close()  # closing twice is harmless
    assert renderer.context.closed
    with pytest.raises(RendererError, match=r"renderer is closed.*create a new Renderer"):
        renderer.render(camera)
    with pytest.raises(RendererError, match="renderer is closed"):
        renderer.set_light(LightConfig())
