"""``python -m stack.sim_dart.run``: the simulator as the bus node that owns the arm.

By default it runs the grasp task of ``stack/ArmGrasp-v0`` behind the arm node: it publishes joint
states and camera images, executes joint commands, and serves reset (with a seed) and status.
``--local`` runs one seeded episode without the bus instead: a scripted reach and grasp, a
printout of each phase, and a PNG of the camera at the end of each phase, side by side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from stack import cli
from stack.bus.arm_node import add_arm_arguments, serve_arm
from stack.bus.node import HelpFormatter
from stack.sim_dart.config import (
    OBJECT_PRESETS,
    RandomizationConfig,
    SceneCameraConfig,
    SimConfig,
    WristCameraConfig,
)
from stack.sim_dart.driver import SimDriver
from stack.sim_dart.scripted import PhaseRecord, scripted_grasp


def _integer(text: str, least: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"{what} must be at least {least}, got {value}")
    return value


def seed_type(text: str) -> int:
    """``--seed``: an integer >= 0 (numpy's generators take no negative seeds)."""
    return _integer(text, 0, "the seed")


def size_type(text: str) -> int:
    """``--size``: an image side of at least 1 px."""
    return _integer(text, 1, "the image size [px]")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m stack.sim_dart.run",
        description="The DART simulator as the bus's arm node (the grasp task's episodes, reset by "
        "seed over the bus), or with --local a scripted reach and grasp of one seeded episode, "
        "printing each phase and writing the camera's frames to a PNG.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--local", action="store_true", help="no bus: one scripted grasp, then exit")
    add_arm_arguments(parser)
    parser.add_argument(
        "--seed", type=seed_type, default=0, help="episode seed (>= 0): object placement and randomisation"
    )
    parser.add_argument(
        "--camera", choices=("scene", "wrist"), default="scene", help="camera whose frames are saved"
    )
    parser.add_argument("--size", type=size_type, default=84, help="image width and height [px], >= 1")
    parser.add_argument("--object", choices=sorted(OBJECT_PRESETS), default="cube", help="target object")
    parser.add_argument(
        "--randomize",
        action="store_true",
        help="switch on all domain randomisation (light, colours, camera, noise)",
    )
    parser.add_argument(
        "--png", type=Path, default=Path("runs/sim_dart/grasp.png"), help="where to write the frames"
    )
    return parser.parse_args(argv)


def serve(args: argparse.Namespace) -> int:
    """The arm node over the grasp task's simulator, until killed or ``--duration``."""
    from stack.policy.task import GraspTask  # the task joins sim, IK and perception: above this package

    task = GraspTask()
    serve_arm(task.driver, args, task=task)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.local:
        return serve(args)
    config = SimConfig(
        object=OBJECT_PRESETS[args.object],
        scene_camera=SceneCameraConfig(width=args.size, height=args.size),
        wrist_camera=WristCameraConfig(width=args.size, height=args.size),
        randomization=RandomizationConfig.all_on() if args.randomize else RandomizationConfig(),
    )
    driver = SimDriver(config=config, seed=args.seed)
    frames: list[np.ndarray] = []
    with driver:
        driver.activate()
        where = np.round(driver.object_pose()[:3, 3], 3)
        print(f"seed {args.seed}: object at {where} m; renderer on {driver.renderer.backend}")

        def snapshot(_: PhaseRecord) -> None:
            frames.append(driver.render(args.camera)[0])

        report = scripted_grasp(driver, on_phase=snapshot)
    print(report.summary())
    args.png.parent.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    Image.fromarray(np.concatenate(frames, axis=1)).save(args.png)
    print(f"wrote {args.png} ({len(frames)} frames: {', '.join(p.name for p in report.phases)})")
    return 0 if report.success else 1


if __name__ == "__main__":
    cli.run(main)
