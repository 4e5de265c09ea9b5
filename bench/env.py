"""Environment steps per second: ``stack/ArmGrasp-v0`` against PyBullet's ``KukaCamGymEnv`` at 84 x 84.

One of our steps is the whole task step: the action through the QP IK, physics for one control
period (48 ms, 8 DART steps of 6 ms), an 84 px RGB-D frame of the observation's camera (the wrist
camera), and the perception processor. The peer is PyBullet's camera grasping env with its camera
set to 84 x 84, stepped the same way (uniform random actions, reset when an episode ends, resets
counted in the time).

Measured side by side in one run: after ``--warmup`` seconds of untimed stepping of each,
``--rounds`` rounds, each timing every contender for ``--seconds``, the order reversed every round
so that changing machine load hits all alike; medians over the rounds. The ratio to PyBullet is the
median of the rounds' own ratios (the two contenders of one round ran seconds apart, under the
same load). Beside wall-clock rates come rates per second of the process's CPU time
(``*_per_cpu_s``), which a busy machine disturbs far less: a process that waits for a core uses no
CPU time meanwhile. The 2-env vector is
``stack.policy.vector.make_vector_env`` as training makes it (``InlineVectorEnv``: env 0 steps in
this process while env 1 steps in a worker; same-step autoreset; only the ``is_success`` info entry
passed on), beside gymnasium's ``AsyncVectorEnv`` (a worker process per env, observations through
shared memory, the same autoreset and info); both count env steps (two per vector step).
``vector_parent_cpu_ms`` is this process's CPU time per vector step of ``AsyncVectorEnv``, spent
while its workers wait. For reference, two env processes without a vector env (``EnvPair``): in
lockstep through a shared-memory spin barrier (no messages; the least a lockstep vector waits)
and free-running (what the two cores give two envs at all); ``vector_2_of_lockstep_pair`` is the
2-env vector's rate over the lockstep pair's, median of the rounds. The breakdown of our step is measured
inside real steps under the same random actions: each part's median time per step [ms], and
``rest_ms``, the env's own code between them (action check, outcome, reward, info).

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
import multiprocessing
import os
import platform
import sys
import time
import types
from collections.abc import Callable
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

# Runnable as `python bench/env.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import gymnasium as gym

import stack
from stack.policy.env import ArmGraspEnv
from stack.policy.vector import InlineVectorEnv, KeepInfoFactory, make_vector_env

Stepper = Callable[[], None]
TRAINING_INFO_KEYS = ("is_success",)
"""The ``info`` entries training reads from a vector env (``info["final_info"]["is_success"]``)."""


def rate(step: Stepper, seconds: float, per_call: int = 1) -> tuple[float, float]:
    """Env steps per second of wall-clock time and per second of this process's CPU time.

    ``step`` is called for about ``seconds`` [s]; each call counts ``per_call`` env steps.
    """
    step()  # warm
    n = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    while (elapsed := time.perf_counter() - start) < seconds:
        step()
        n += 1
    cpu = time.process_time() - cpu_start
    return n * per_call / elapsed, n * per_call / max(cpu, 1e-9)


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
    # As training makes it (``stack.policy.vector.make_vector_env``, with the one info entry training
    # reads): an env that ends resets within the same step, so every vector step is n env steps, as
    # every call of ``ours_single`` is one.
    envs = make_vector_env(make_env, n, info_keys=TRAINING_INFO_KEYS, context="forkserver")
    return _vector_stepper(envs, seed, n)


def gymnasium_vector(seed: int, n: int = 2) -> tuple[Stepper, Callable[[], None]]:
    # Gymnasium's own: a worker process per env, the same autoreset and info entry as training's.
    envs = gym.vector.AsyncVectorEnv(
        [KeepInfoFactory(make_env, TRAINING_INFO_KEYS)] * n,
        shared_memory=True,
        context="forkserver",
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    return _vector_stepper(envs, seed, n)


def _vector_stepper(
    envs: InlineVectorEnv | gym.vector.AsyncVectorEnv, seed: int, n: int
) -> tuple[Stepper, Callable[[], None]]:
    envs.reset(seed=[seed + i for i in range(n)])
    rng = np.random.default_rng(seed)

    def step() -> None:
        envs.step(rng.uniform(-1, 1, (n, 3)).astype(np.float32))

    return step, envs.close


class EnvPair:
    """Two env processes and no vector env: what two envs reach on this machine, for reference.

    Each process steps its own task env with uniform random actions for the given time. In
    lockstep each waits after every step until the other has finished the same step (a spin on
    two shared-memory counters, no messages): the least any lockstep vector env waits. Free, they
    never wait: what the two cores give two envs at all.
    """

    def __init__(self, seed: int) -> None:
        ctx: Any = multiprocessing.get_context("forkserver")
        self.counters = shared_memory.SharedMemory(create=True, size=8 * 5)
        self._view = np.ndarray((5,), np.int64, self.counters.buf)  # step 0, step 1, ready 0, 1, stop
        self.pipes: list[Connection] = []
        self.processes = []
        for index in range(2):
            parent_end, child_end = ctx.Pipe()
            process = ctx.Process(
                target=_pair_worker, args=(index, self.counters.name, child_end, seed + index), daemon=True
            )
            process.start()
            self.pipes.append(parent_end)
            self.processes.append(process)

    def rate(self, seconds: float, lockstep: bool) -> float:
        """Env steps per second of the two together, over ``seconds``."""
        self._view[:] = 0
        for pipe in self.pipes:
            pipe.send((seconds, lockstep))
        return float(sum(pipe.recv() for pipe in self.pipes))

    def close(self) -> None:
        for pipe in self.pipes:
            pipe.send(None)
        for process in self.processes:
            process.join(timeout=10)
        del self._view
        self.counters.close()
        self.counters.unlink()


def _pair_worker(index: int, counters_name: str, pipe: Connection, seed: int) -> None:
    step, close = ours_single(seed)
    counters = shared_memory.SharedMemory(name=counters_name)
    shared = np.ndarray((5,), np.int64, counters.buf)
    mine, other, stop = index, 1 - index, 4
    while (command := pipe.recv()) is not None:
        seconds, lockstep = command
        for _ in range(20):  # warm
            step()
        shared[2 + mine] = 1
        while shared[2 + other] == 0:
            pass
        steps, start = 0, time.perf_counter()
        while not shared[stop]:
            step()
            steps += 1
            if index == 0 and time.perf_counter() - start >= seconds:
                shared[stop] = 1  # env 0 keeps the time; env 1 stops when it sees this
            if lockstep:
                shared[mine] = steps
                while shared[other] < steps and not shared[stop]:
                    pass
        pipe.send(steps / (time.perf_counter() - start))
    del shared
    counters.close()
    close()


def load_kuka_cam_env() -> type:
    """``KukaCamGymEnv`` without running ``pybullet_envs/__init__.py``."""
    from packaging.version import parse

    shim = types.ModuleType("pkg_resources")
    shim.parse_version = parse  # type: ignore[attr-defined]  # the one name the env modules import from it
    sys.modules.setdefault("pkg_resources", shim)
    spec = importlib.util.find_spec("pybullet_envs")
    if spec is None or spec.submodule_search_locations is None:
        raise SystemExit("pybullet is not installed; `make bench` installs it (with the other peers)")
    if "pybullet_envs" not in sys.modules:
        package = types.ModuleType("pybullet_envs")
        package.__path__ = list(spec.submodule_search_locations)
        sys.modules["pybullet_envs"] = package
    with contextlib.redirect_stdout(sys.stderr):  # it prints its directory; stdout holds the JSON
        try:
            module = importlib.import_module("pybullet_envs.bullet.kukaCamGymEnv")
        except ModuleNotFoundError as error:  # the env needs the old gym too
            raise SystemExit(
                f"{error.name} is not installed; `make bench` installs it (with the other peers)"
            ) from None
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


def breakdown(seed: int, steps: int = 1000) -> dict[str, float]:
    """Median time [ms] per step of each part of our step, timed inside real steps.

    The parts' methods are wrapped on this one env's objects; the actions are uniform random, as
    in the rate measurement, so the arm moves, touches and resets as it does there.
    """
    env = ArmGraspEnv()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spent: dict[str, float] = {}

    def timed(owner: object, method: str, part: str) -> None:
        call = getattr(owner, method)

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                spent[part] += time.perf_counter() - start

        setattr(owner, method, wrapper)

    timed(env.sim, "step", "physics_ms")  # one control period (and the grasp's, on a reaching step)
    timed(env.ik, "solve", "ik_ms")
    timed(env.sim, "render", "render_ms")
    timed(env.processor, "step", "perception_ms")
    parts = ("physics_ms", "ik_ms", "render_ms", "perception_ms")
    samples: dict[str, list[float]] = {name: [] for name in (*parts, "rest_ms", "env_step_ms")}
    for _ in range(steps):
        spent.update(dict.fromkeys(parts, 0.0))
        start = time.perf_counter()
        *_, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        total = time.perf_counter() - start
        for name in parts:
            samples[name].append(spent[name])
        samples["rest_ms"].append(total - sum(spent.values()))
        samples["env_step_ms"].append(total)
        if terminated or truncated:
            env.reset()
    env.close()
    return {name: float(np.median(values) * 1e3) for name, values in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=3.0, help="time per contender per round [s]")
    parser.add_argument("--rounds", type=int, default=3, help="rounds; the order is reversed every round")
    parser.add_argument(
        "--warmup", type=float, default=1.0, help="untimed stepping of each contender before the rounds [s]"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes and the random actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args()

    contenders = {
        "env_steps_per_s": (ours_single, 1),
        "pybullet_kukacam84_steps_per_s": (pybullet_kukacam, 1),
        "env_steps_per_s_2_vector": (ours_vector, 2),
        "gymnasium_async_steps_per_s_2_vector": (gymnasium_vector, 2),
    }
    built = {name: (make(args.seed), per_call) for name, (make, per_call) in contenders.items()}
    pair = EnvPair(args.seed + 10)
    pairs = {"pair_lockstep_steps_per_s": True, "pair_free_steps_per_s": False}
    rates: dict[str, list[float]] = {name: [] for name in (*contenders, *pairs)}
    cpu_rates: dict[str, list[float]] = {name: [] for name in contenders}
    order = [*contenders, *pairs]
    # Untimed, each in-process contender once: just built, the first one timed ran 10-30 % slow.
    for (step, _), per_call in built.values():
        rate(step, args.warmup, per_call)
    for _ in range(args.rounds):
        for name in order:
            if name in pairs:
                rates[name].append(pair.rate(args.seconds, lockstep=pairs[name]))
                continue
            (step, _), per_call = built[name]
            wall, cpu = rate(step, args.seconds, per_call)
            rates[name].append(wall)
            cpu_rates[name].append(cpu)
        order.reverse()
    for (_, close), _ in built.values():
        close()
    pair.close()

    ours, peer = "env_steps_per_s", "pybullet_kukacam84_steps_per_s"
    result: dict[str, Any] = {name: float(np.median(values)) for name, values in rates.items()}
    result["ratio_vs_pybullet_kukacam84"] = float(np.median(np.divide(rates[ours], rates[peer])))
    for name, key in (
        ("env_steps_per_s_2_vector", "vector_2_scaling"),
        ("pair_lockstep_steps_per_s", "pair_lockstep_scaling"),
        ("pair_free_steps_per_s", "pair_free_scaling"),
    ):
        result[key] = float(np.median(np.divide(rates[name], rates[ours])))
    result["vector_2_of_lockstep_pair"] = float(
        np.median(np.divide(rates["env_steps_per_s_2_vector"], rates["pair_lockstep_steps_per_s"]))
    )
    # The vector's work runs in its worker processes, whose CPU time this process does not see.
    for name in (ours, peer):
        result[name.replace("_per_s", "_per_cpu_s")] = float(np.median(cpu_rates[name]))
    result["ratio_vs_pybullet_kukacam84_cpu"] = float(np.median(np.divide(cpu_rates[ours], cpu_rates[peer])))
    result["gymnasium_async_2_scaling"] = float(
        np.median(np.divide(rates["gymnasium_async_steps_per_s_2_vector"], rates[ours]))
    )
    vector = "gymnasium_async_steps_per_s_2_vector"
    result["vector_parent_cpu_ms"] = float(np.median(np.divide(2e3, cpu_rates[vector])))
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
    for name in rates:
        print(f"{name:36s} {result[name]:9.1f}   {result['rounds'][name]}")
    print(f"ours / PyBullet KukaCamGymEnv 84 px: {result['ratio_vs_pybullet_kukacam84']:.1f} x")
    print(
        f"per CPU second: ours {result['env_steps_per_cpu_s']:.1f}, PyBullet "
        f"{result['pybullet_kukacam84_steps_per_cpu_s']:.1f}, "
        f"{result['ratio_vs_pybullet_kukacam84_cpu']:.1f} x"
    )
    print(
        f"2-env vector / 1 env: {result['vector_2_scaling']:.2f} x; gymnasium's AsyncVectorEnv "
        f"{result['gymnasium_async_2_scaling']:.2f} x (its parent's CPU "
        f"{result['vector_parent_cpu_ms']:.3f} ms per vector step)"
    )
    print(
        f"two env processes, no vector env: lockstep {result['pair_lockstep_scaling']:.2f} x, free "
        f"{result['pair_free_scaling']:.2f} x one env; the 2-env vector reaches "
        f"{result['vector_2_of_lockstep_pair']:.0%} of the lockstep pair"
    )
    print(
        "our step's parts [ms, median]: " + ", ".join(f"{k} {v:.3f}" for k, v in result["breakdown"].items())
    )
    print(f"cpus {result['machine']['cpus']}, 1-min load {result['machine']['load_average_1min']:.1f}")


if __name__ == "__main__":
    main()
