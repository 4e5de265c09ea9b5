"""Environment steps per second: ``stack/ArmGrasp-v0`` against PyBullet's ``KukaCamGymEnv`` at 84 x 84.

One of our steps is the whole task step: the action through the QP IK, physics for one control
period (0.05 s, 12 DART steps), an 84 px RGB-D frame of the scene camera, and the perception
processor. The peer is PyBullet's camera grasping env with its camera set to 84 x 84, stepped the
same way (uniform random actions, reset when an episode ends, resets counted in the time).

Measured side by side in one run: ``--rounds`` rounds, each timing every contender for
``--seconds``, the order reversed every round so that changing machine load hits all alike;
medians over the rounds. The 2-env vector is gymnasium's ``AsyncVectorEnv`` (one process per env)
and counts env steps (two per vector step). A breakdown of our step (median per call) comes with it.

PyBullet's ``pybullet_envs`` package does not import beside gym 0.26 (its ``__init__`` registers
envs through an API gym removed), and its env modules import ``pkg_resources``, which setuptools
no longer ships; so the env module is loaded with a bare package stub and ``packaging``'s
``parse_version`` in place of ``pkg_resources``. Old ``gym`` itself is in the ``bench`` extra.

    python bench/env.py            # table
    python bench/env.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import json
import os
import platform
import sys
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

# Runnable as `python bench/env.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import gymnasium as gym

import stack
from stack.policy.env import ArmGraspEnv

Stepper = Callable[[], None]


def rate(step: Stepper, seconds: float, per_call: int = 1) -> float:
    """Calls of ``step`` per second over about ``seconds`` [s], times ``per_call`` env steps each."""
    step()  # warm
    n = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        step()
        n += 1
    return n * per_call / elapsed


def ours_single(seed: int) -> tuple[Stepper, Callable[[], None]]:
    env = ArmGraspEnv()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)

    def step() -> None:
        *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if terminated or truncated:
            env.reset()

    return step, env.close


def make_env() -> gym.Env:
    return gym.make(stack.ENV_ID)


def ours_vector(seed: int, n: int = 2) -> tuple[Stepper, Callable[[], None]]:
    envs = gym.vector.AsyncVectorEnv([make_env] * n, context="forkserver")
    envs.reset(seed=[seed + i for i in range(n)])
    rng = np.random.default_rng(seed)

    def step() -> None:
        envs.step(rng.uniform(-1, 1, (n, 3)).astype(np.float32))  # resets itself (next step)

    return step, envs.close


def load_kuka_cam_env() -> type:
    """``KukaCamGymEnv`` without running ``pybullet_envs/__init__.py``."""
    from packaging.version import parse

    shim = types.ModuleType("pkg_resources")
    shim.parse_version = parse  # type: ignore[attr-defined]  # the one name the env modules import from it
    sys.modules.setdefault("pkg_resources", shim)
    spec = importlib.util.find_spec("pybullet_envs")
    if spec is None or spec.submodule_search_locations is None:
        raise SystemExit("pybullet is not installed; install the bench extra: pip install -e '.[bench]'")
    if "pybullet_envs" not in sys.modules:
        package = types.ModuleType("pybullet_envs")
        package.__path__ = list(spec.submodule_search_locations)
        sys.modules["pybullet_envs"] = package
    with contextlib.redirect_stdout(sys.stderr):  # it prints its directory; stdout holds the JSON
        module = importlib.import_module("pybullet_envs.bullet.kukaCamGymEnv")
    return module.KukaCamGymEnv


def pybullet_kukacam(seed: int, size: int = 84) -> tuple[Stepper, Callable[[], None]]:
    with contextlib.redirect_stdout(sys.stderr):
        env = load_kuka_cam_env()(renders=False, isDiscrete=False)
    env._width = env._height = size  # the camera image it renders every step
    env.reset()
    rng = np.random.default_rng(seed)

    def step() -> None:
        _, _, done, _ = env.step(rng.uniform(-1, 1, 3))
        if done:
            env.reset()

    return step, env.close


def breakdown(seed: int, calls: int = 300) -> dict[str, float]:
    """Median time [ms] of each part of our step, called apart from the others."""
    env = ArmGraspEnv()
    env.reset(seed=seed)
    q = env.sim.read_state().positions
    dx = np.array([0.01, -0.01, 0.005])
    rgb, depth = env.sim.render("scene")

    def whole_step() -> None:
        *_, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
        if terminated or truncated:
            env.reset()

    parts: dict[str, Callable[[], object]] = {
        "physics_ms": env.sim.step,
        "ik_ms": lambda: env.ik.solve(q, dx),
        "render_ms": lambda: env.sim.render("scene"),
        "perception_ms": lambda: env.processor.step(rgb, depth),
        "env_step_ms": whole_step,
    }
    result = {}
    for name, call in parts.items():
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        result[name] = float(np.median(times) * 1e3)
    env.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="time per contender per round [s]")
    parser.add_argument("--rounds", type=int, default=3, help="rounds; the order is reversed every round")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes and the random actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()

    contenders = {
        "env_steps_per_s": (ours_single, 1),
        "pybullet_kukacam84_steps_per_s": (pybullet_kukacam, 1),
        "env_steps_per_s_2_vector": (ours_vector, 2),
    }
    built = {name: (make(args.seed), per_call) for name, (make, per_call) in contenders.items()}
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    order = list(contenders)
    for _ in range(args.rounds):
        for name in order:
            (step, _), per_call = built[name]
            rates[name].append(rate(step, args.seconds, per_call))
        order.reverse()
    for (_, close), _ in built.values():
        close()

    result: dict[str, Any] = {name: float(np.median(values)) for name, values in rates.items()}
    result["ratio_vs_pybullet_kukacam84"] = (
        result["env_steps_per_s"] / result["pybullet_kukacam84_steps_per_s"]
    )
    result["vector_2_scaling"] = result["env_steps_per_s_2_vector"] / result["env_steps_per_s"]
    result["breakdown"] = breakdown(args.seed)
    result["rounds"] = {name: [round(v, 1) for v in values] for name, values in rates.items()}
    result["machine"] = {
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "python": platform.python_version(),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"{'contender':36s} {'steps/s':>9s}   rounds")
    for name in contenders:
        print(f"{name:36s} {result[name]:9.1f}   {result['rounds'][name]}")
    print(f"ours / PyBullet KukaCamGymEnv 84 px: {result['ratio_vs_pybullet_kukacam84']:.1f} x")
    print(f"2-env vector / 1 env: {result['vector_2_scaling']:.2f} x")
    print(
        "our step's parts [ms, median]: " + ", ".join(f"{k} {v:.3f}" for k, v in result["breakdown"].items())
    )
    print(f"cpus {result['machine']['cpus']}, 1-min load {result['machine']['load_average_1min']:.1f}")


if __name__ == "__main__":
    main()
