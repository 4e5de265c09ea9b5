"""Camera rendering and physics speed of the simulator, beside PyBullet and MuJoCo on the same arm.

    python bench/render.py [--json] [--frames N]

In one run on one machine: this renderer at 84x84 and 128x128 (RGB and depth from one pass),
a DART physics step with the cube on the table and with it held, the simulator's share of an
environment step (physics for one control period + one 84x84 render), and, each in its own
process, PyBullet's ``getCameraImage`` with its TinyRenderer and MuJoCo's offscreen renderer
(shadows off, and on) on the same arm URDF with a comparable table, cube and camera. Figures
are medians over batches of frames (best of three rounds, as the machine is shared); ``--json``
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stack.robot.scene import BASE_POSITION, FLOOR_Z, PEDESTAL_RADIUS, TABLE_CENTER_XY, TABLE_SIZE  # noqa: E402
from stack.robot.urdf import ARM_URDF, SCENE_URDF  # noqa: E402
from stack.sim_dart.camera import look_at  # noqa: E402
from stack.sim_dart.config import SceneCameraConfig  # noqa: E402

CAMERA = SceneCameraConfig()
CUBE = (0.6, 0.1, 0.02)
MARKER = "\nresult: "


def median_seconds(work: Callable[[], object], count: int, batch: int = 10, rounds: int = 3) -> float:
    """Time of one call [s]: the median over batches of ``batch`` calls, best of ``rounds`` rounds.

    The machine is shared; the best round's median is the least disturbed estimate.
    """
    for _ in range(5 * batch):  # warm up: the first frames also compile llvmpipe's shader variants
        work()
    medians = []
    for _ in range(rounds):
        samples = []
        for _ in range(max(1, count // (batch * rounds))):
            start = time.perf_counter()
            for _ in range(batch):
                work()
            samples.append((time.perf_counter() - start) / batch)
        medians.append(float(np.median(samples)))
    return min(medians)


def bench_ours(frames: int) -> dict[str, float | str]:
    from stack.drivers.interface import JointCommand
    from stack.sim_dart.driver import SimDriver
    from stack.sim_dart.reach import TcpIk
    from stack.sim_dart.scripted import GraspConfig, scripted_grasp

    ik = TcpIk()
    with SimDriver(seed=0) as driver:
        driver.activate()
        driver.world.place_object(*CUBE[:2])
        camera = driver.camera("scene")
        renderer = driver.renderer
        result: dict[str, float | str] = {"backend": renderer.backend}
        result["render_fps_84"] = 1.0 / median_seconds(lambda: driver.render("scene"), frames)
        big = camera.scaled(128, 128)
        result["render_fps_128"] = 1.0 / median_seconds(lambda: renderer.render(big), frames)
        result["render_fps_84_wrist"] = 1.0 / median_seconds(lambda: driver.render("wrist"), frames)

        # An environment-like loop: the arm sweeps back and forth over the table, cube resting.
        start = driver.tcp_pose()
        sweep = [start[:3, 3] + (0.2 * math.sin(k / 20), 0.15 * math.cos(k / 13), -0.1) for k in range(200)]
        targets, q = [], driver.read_state().positions
        for point in sweep:
            q = ik.solve(point, start[:3, :3], q).positions
            targets.append(q)
        index = iter(range(10**9))

        def control() -> None:
            driver.send(JointCommand(targets[next(index) % len(targets)], 1.0))
            driver.step()

        def env_step() -> None:
            control()
            driver.render("scene")

        result["control_period_ms_free"] = 1e3 * median_seconds(control, frames)
        result["sim_share_ms"] = 1e3 * median_seconds(env_step, frames)
        result["dart_step_us_free"] = 1e6 * median_seconds(driver.world.physics_step, frames)

        driver.reset(0)
        grasp = scripted_grasp(driver, GraspConfig(hold_time=0.2), ik=ik)
        if not grasp.success:
            raise RuntimeError(f"the grasp for the held-cube timing failed:\n{grasp.summary()}")
        result["dart_step_us_held"] = 1e6 * median_seconds(driver.world.physics_step, frames)
        result["control_period_ms_held"] = 1e3 * median_seconds(driver.step, frames)

        def held_step() -> None:
            driver.step()
            driver.render("scene")

        result["sim_share_held_ms"] = 1e3 * median_seconds(held_step, frames)
        if not driver.is_held():
            raise RuntimeError("the cube slipped out of the hand during the held-cube timing")
        physics = driver.config.physics
        result["time_step_ms"] = 1e3 * physics.time_step
        result["control_period_ms"] = 1e3 * physics.control_period
    return result


def home_positions() -> np.ndarray:
    """The simulator's home pose (6,) [rad], so every renderer draws the same arm."""
    from stack.sim_dart.config import SimConfig
    from stack.sim_dart.reach import TcpIk, down_rotation

    config = SimConfig()
    return TcpIk().solve(np.asarray(config.home_tcp), down_rotation(config.home_yaw)).positions


def bench_pybullet(frames: int) -> dict[str, float | str]:
    import pybullet as p

    client = p.connect(p.DIRECT)
    arm = p.loadURDF(str(ARM_URDF), useFixedBase=True, physicsClientId=client)
    names = {
        p.getJointInfo(arm, j, physicsClientId=client)[1].decode(): j for j in range(p.getNumJoints(arm))
    }
    for i, angle in enumerate(home_positions(), start=1):
        p.resetJointState(arm, names[f"joint_{i}"], angle, physicsClientId=client)
    p.loadURDF(str(SCENE_URDF), useFixedBase=True, physicsClientId=client)
    box = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.02] * 3, rgbaColor=[0.85, 0.1, 0.1, 1])
    p.createMultiBody(0.1, -1, box, basePosition=CUBE, physicsClientId=client)
    view = p.computeViewMatrix(CAMERA.eye, CAMERA.target, CAMERA.up)
    projection = p.computeProjectionMatrixFOV(math.degrees(CAMERA.fov_y), 1.0, CAMERA.near, CAMERA.far)

    def frame(size: int) -> None:
        p.getCameraImage(size, size, view, projection, renderer=p.ER_TINY_RENDERER, physicsClientId=client)

    result: dict[str, float | str] = {
        "pybullet_fps_84": 1.0 / median_seconds(lambda: frame(84), frames),
        "pybullet_fps_128": 1.0 / median_seconds(lambda: frame(128), max(20, frames // 4)),
    }
    p.disconnect(client)
    return result


def bench_mujoco(frames: int) -> dict[str, float | str]:
    import mujoco

    spec = mujoco.MjSpec.from_file(str(ARM_URDF))
    world = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    wood, dark = [0.55, 0.42, 0.30, 1], [0.15, 0.15, 0.17, 1]
    (tx, ty, tz), (cx, cy) = TABLE_SIZE, TABLE_CENTER_XY
    world.add_geom(type=box, size=[tx / 2, ty / 2, tz / 2], pos=[cx, cy, -tz / 2], rgba=wood)
    leg = -tz - FLOOR_Z
    for sx in (-1, 1):
        for sy in (-1, 1):
            at = [cx + sx * (tx / 2 - 0.05), cy + sy * (ty / 2 - 0.05), FLOOR_Z + leg / 2]
            world.add_geom(type=box, size=[0.025, 0.025, leg / 2], pos=at, rgba=wood)
    bx, by, bz = BASE_POSITION
    column = bz - 0.30 - FLOOR_Z
    world.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[PEDESTAL_RADIUS, column / 2, 0],
        pos=[bx, by, FLOOR_Z + column / 2],
        rgba=dark,
    )
    world.add_geom(type=box, size=[2, 2, 0.01], pos=[0.3, 0, FLOOR_Z - 0.01], rgba=[0.8, 0.8, 0.8, 1])
    cube = world.add_body(pos=list(CUBE))
    cube.add_freejoint()
    cube.add_geom(type=box, size=[0.02] * 3, rgba=[0.85, 0.1, 0.1, 1], mass=0.1)
    # MuJoCo cameras look along their -z with y up: the OpenCV axes with y and z negated.
    rotation = look_at(CAMERA.eye, CAMERA.target, CAMERA.up)[:3, :3]
    world.add_camera(
        name="scene",
        pos=list(CAMERA.eye),
        xyaxes=[*rotation[:, 0], *(-rotation[:, 1])],
        fovy=math.degrees(CAMERA.fov_y),
    )
    world.add_light(type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[-0.3, 0.2, -1.0], pos=[0, 0, 3])
    model = spec.compile()
    data = mujoco.MjData(model)
    for i, angle in enumerate(home_positions(), start=1):
        data.qpos[model.joint(f"joint_{i}").qposadr[0]] = angle
    mujoco.mj_forward(model, data)
    result: dict[str, float | str] = {}
    for shadows in (False, True):
        renderer = mujoco.Renderer(model, 84, 84)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows

        def frame(renderer: mujoco.Renderer = renderer, shadows: bool = shadows) -> None:
            renderer.update_scene(data, camera="scene")
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
            renderer.render()

        key = "mujoco_fps_84_shadows" if shadows else "mujoco_fps_84"
        result[key] = 1.0 / median_seconds(frame, frames)
        renderer.close()
    return result


PEERS = {"pybullet": bench_pybullet, "mujoco": bench_mujoco}


def run_peer(name: str, frames: int) -> dict[str, float | str]:
    """A peer in a fresh interpreter, so its GL state and ours never meet."""
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa")}
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    command = [sys.executable, __file__, "--peer", name, "--frames", str(frames)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        last = done.stderr.strip().splitlines()[-1:] or ["(no output)"]
        hint = " `make bench` installs it (with the other peers)." if "ModuleNotFoundError" in last[0] else ""
        raise SystemExit(f"the {name} peer failed: {last[0]}.{hint}")
    output = done.stdout
    # PyBullet writes its loader's warnings to stdout, without line ends.
    result: dict[str, float | str] = json.loads(output[output.rindex(MARKER) + len(MARKER) :].strip())
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--frames", type=int, default=1000, help="frames (or steps) timed per figure")
    parser.add_argument("--peer", choices=sorted(PEERS), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.peer:
        print(MARKER + json.dumps(PEERS[args.peer](args.frames)))
        return
    result: dict[str, float | str] = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average_1min": os.getloadavg()[0],
    }
    result |= bench_ours(args.frames)
    for name in PEERS:
        result |= run_peer(name, args.frames)
    result["render_vs_pybullet_84"] = float(result["render_fps_84"]) / float(result["pybullet_fps_84"])
    result["render_vs_mujoco_84"] = float(result["render_fps_84"]) / float(result["mujoco_fps_84"])
    if args.json:
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in result.items()}))
        return
    rows = [
        ("this renderer, 84x84 scene (rgb + depth)", f"{result['render_fps_84']:.0f} frames/s"),
        ("this renderer, 128x128", f"{result['render_fps_128']:.0f} frames/s"),
        ("this renderer, 84x84 wrist camera", f"{result['render_fps_84_wrist']:.0f} frames/s"),
        ("PyBullet TinyRenderer, 84x84", f"{result['pybullet_fps_84']:.0f} frames/s"),
        ("PyBullet TinyRenderer, 128x128", f"{result['pybullet_fps_128']:.0f} frames/s"),
        ("MuJoCo offscreen, 84x84, shadows off (rgb)", f"{result['mujoco_fps_84']:.0f} frames/s"),
        ("MuJoCo offscreen, 84x84, shadows on (rgb)", f"{result['mujoco_fps_84_shadows']:.0f} frames/s"),
        ("DART step, cube on the table", f"{result['dart_step_us_free']:.0f} us"),
        ("DART step, cube held", f"{result['dart_step_us_held']:.0f} us"),
        ("one control period, arm moving", f"{result['control_period_ms_free']:.3f} ms"),
        ("sim share of an env step (control period + render)", f"{result['sim_share_ms']:.3f} ms"),
        ("sim share, cube held", f"{result['sim_share_held_ms']:.3f} ms"),
    ]
    width = max(len(name) for name, _ in rows)
    print(f"{result['machine']}, load {result['load_average_1min']:.2f}, backend {result['backend']}")
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    ratios = result["render_vs_pybullet_84"], result["render_vs_mujoco_84"]
    print(f"84x84 frame rate over PyBullet's {ratios[0]:.1f}x, over MuJoCo's {ratios[1]:.1f}x")


if __name__ == "__main__":
    main()
