"""Vector environments as training steps them.

:class:`InlineVectorEnv` steps its first env in this process while the others step in worker
processes: on the 2-core machine two envs then keep both cores busy, where gymnasium's
``AsyncVectorEnv`` (a worker per env) also wakes a third, waiting process on every step and
spends part of each step's time on the pipes and on waking the workers (``python bench/env.py``
runs both). Its steps are gymnasium's same-step autoreset, the observations, rewards, ends and
infos the same as ``AsyncVectorEnv``'s (tests/test_policy_vector.py). A step's action and
observation cross the pipes as raw bytes when they are arrays of the env's Box spaces (3-5 % more
steps per second with two task envs than pickling them), anything else pickled.

Nothing here imports the simulator: any env factory works (the task, or a test's toy env).
"""

from __future__ import annotations

import math
import multiprocessing
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import CloudpickleWrapper, batch_space
from numpy.typing import NDArray

from stack.policy.exceptions import InvalidConfig, PolicyError

EnvFactory = Callable[[], gym.Env]
"""Makes one environment (in a vector env's worker process; it must pickle)."""


class KeepInfo(gym.Wrapper[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8], NDArray[np.float32]]):
    """Passes on only the ``info`` entries named in ``keys``; the rest of each step is unchanged.

    A named entry that the env does not give is left out (training reads ``is_success`` when an
    env reports it).
    """

    def __init__(self, env: gym.Env, keys: Sequence[str]) -> None:
        super().__init__(env)
        self.keys = tuple(keys)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.uint8], dict[str, Any]]:
        """The wrapped env's reset, its info cut to ``keys``."""
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._kept(info)

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.uint8], SupportsFloat, bool, bool, dict[str, Any]]:
        """The wrapped env's step, its info cut to ``keys``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._kept(info)

    def _kept(self, info: dict[str, Any]) -> dict[str, Any]:
        return {key: info[key] for key in self.keys if key in info}


@dataclass(frozen=True)
class KeepInfoFactory:
    """``make_env`` wrapped in ``KeepInfo``, as a picklable callable."""

    make_env: EnvFactory
    keys: tuple[str, ...]

    def __call__(self) -> gym.Env:
        return KeepInfo(self.make_env(), self.keys)


StepResult = tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]
"""One env's (observation, reward, terminated, truncated, info) after a same-step autoreset."""


def _step_and_reset(env: gym.Env, action: Any) -> StepResult:
    """One step; an episode that ends is reset at once, as gymnasium's same-step autoreset does."""
    obs, reward, terminated, truncated, info = env.step(action)
    if terminated or truncated:
        reset_obs, reset_info = env.reset()
        info = {"final_info": info, "final_obs": obs, **reset_info}
        obs = reset_obs
    return obs, reward, terminated, truncated, info


SPIN = 0.002
"""Seconds a pipe is polled before the wait blocks. A blocked process's core may sleep, and waking
it costs tens of microseconds on a virtual machine; a vector step waits about a millisecond."""


def _wait_readable(pipe: Connection, spin: float) -> None:
    """Return once ``pipe`` has data, or after ``spin`` [s] of polling (the caller then blocks)."""
    deadline = time.perf_counter() + spin
    while not pipe.poll() and time.perf_counter() < deadline:
        pass


_join = b"".join
_RAW_STEP = b"S"
"""First byte of a step command sent as the action's raw bytes (a pickle starts with 0x80)."""


def _array_layout(space: gym.Space[Any]) -> tuple[np.dtype[Any], tuple[int, ...]] | None:
    """(dtype, shape) of a Box space, whose arrays cross the pipes as raw bytes; None for other spaces."""
    if isinstance(space, gym.spaces.Box):
        return space.dtype, space.shape
    return None


def _fits(value: Any, layout: tuple[np.dtype[Any], tuple[int, ...]] | None) -> bool:
    """Whether ``value`` is an array of exactly ``layout``, in one C-ordered block."""
    return (
        layout is not None
        and type(value) is np.ndarray
        and value.dtype == layout[0]
        and value.shape == layout[1]
        and value.flags.c_contiguous
    )


def _worker(make_env: CloudpickleWrapper, pipe: Connection, parent_end: Connection, spin: float) -> None:
    """Serve ``("reset", (seed, options))``, ``("step", action)`` and ``("close", None)`` on ``pipe``.

    A step's action may come as raw bytes (``_RAW_STEP``), and a step's observation goes back as
    raw bytes after a pickled ``("ok_obs", (reward, terminated, truncated, info))`` header, in the
    same message, when they fit the env's Box spaces: pickling a small array costs more than the
    step's other messaging.
    """
    parent_end.close()
    env: gym.Env | None = None
    try:
        env = make_env()
        pipe.send(("ok", (env.observation_space, env.action_space, env.metadata)))
        actions, observations = _array_layout(env.action_space), _array_layout(env.observation_space)
        while True:
            _wait_readable(pipe, spin)
            message = pipe.recv_bytes()
            if actions is not None and message[:1] == _RAW_STEP:
                dtype, shape = actions
                command, data = "step", np.frombuffer(message, dtype, offset=1).reshape(shape).copy()
            else:
                command, data = ForkingPickler.loads(message)
            try:
                if command == "step":
                    result: Any = _step_and_reset(env, data)
                elif command == "reset":
                    seed, options = data
                    result = env.reset(seed=seed, options=options)
                elif command == "close":
                    break
                else:
                    raise PolicyError(f"unknown vector env command {command!r}")
            except Exception as error:  # Reported to the parent, which raises it.
                pipe.send(("error", (repr(error), traceback.format_exc())))
                continue
            if command == "step" and _fits(result[0], observations):
                # One message, so that the parent never waits between a header and its observation.
                header = ForkingPickler.dumps(("ok_obs", result[1:]))
                pipe.send_bytes(_join((header, result[0].reshape(-1).view(np.uint8))))
            else:
                pipe.send(("ok", result))
    except Exception as error:  # The env could not be made: say why, then stop.
        pipe.send(("error", (repr(error), traceback.format_exc())))
    except KeyboardInterrupt:
        pass
    finally:
        if env is not None:
            env.close()
        pipe.close()


class InlineVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` envs stepped at once: env 0 in this process, each other env in its own process.

    Same-step autoreset: an env whose episode ends is reset within the step; its last observation
    and info are in ``infos["final_obs"]`` / ``infos["final_info"]`` (masks ``_final_obs``, ...).
    A worker's exception is raised here as :class:`PolicyError` with the worker's traceback; the
    worker keeps serving, and :meth:`close` stops every worker.

    Args:
        env_fns: one env factory per env; all but the first must pickle (cloudpickle) under ``context``.
        context: multiprocessing start method of the workers; None is Python's default.
        spin: seconds each side polls its pipe before it blocks (see :data:`SPIN`); 0 blocks at once.
    """

    def __init__(self, env_fns: Sequence[EnvFactory], context: str | None = None, spin: float = SPIN) -> None:
        if not env_fns:
            raise InvalidConfig("InlineVectorEnv needs at least one env factory")
        self.num_envs = len(env_fns)
        self.spin = spin
        self._closed = False
        self._pipes: list[Connection] = []
        self._processes: list[multiprocessing.process.BaseProcess] = []
        ctx: Any = multiprocessing.get_context(context)  # typeshed's BaseContext lacks Process
        for index, make_env in enumerate(env_fns[1:], start=1):
            parent_end, child_end = ctx.Pipe()
            process = ctx.Process(
                target=_worker,
                name=f"InlineVectorEnv-worker-{index}",
                args=(CloudpickleWrapper(make_env), child_end, parent_end, spin),
                daemon=True,
            )
            process.start()
            child_end.close()
            self._pipes.append(parent_end)
            self._processes.append(process)
        try:
            self.env = env_fns[0]()
            for index, (observation_space, action_space, _) in enumerate(self._receive(), start=1):
                if observation_space != self.env.observation_space or action_space != self.env.action_space:
                    raise InvalidConfig(
                        f"env {index} has spaces {observation_space}, {action_space}; env 0 has "
                        f"{self.env.observation_space}, {self.env.action_space}: all envs must match"
                    )
        except BaseException:
            self.close()
            raise
        self.single_observation_space = self.env.observation_space
        self.single_action_space = self.env.action_space
        self._actions = _array_layout(self.single_action_space)
        self._observations = _array_layout(self.single_observation_space)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**self.env.metadata, "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        self.render_mode = self.env.render_mode

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        """Reset every env; ``seed`` an int (env i gets ``seed + i``), one seed per env, or None."""
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InvalidConfig(f"{len(seeds)} seeds for {self.num_envs} envs")
        self._send("reset", [(s, options) for s in seeds[1:]])
        results = [self._local(lambda: self.env.reset(seed=seeds[0], options=options)), *self._receive()]
        infos: dict[str, Any] = {}
        for index, (_, info) in enumerate(results):
            infos = self._add_info(infos, info, index)
        return np.stack([obs for obs, _ in results]), infos

    def step(
        self, actions: Any
    ) -> tuple[NDArray[Any], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Step every env with its row of ``actions``; the workers step while this process steps env 0."""
        self._send("step", list(actions[1:]))
        results = [self._local(lambda: _step_and_reset(self.env, actions[0])), *self._receive()]
        infos: dict[str, Any] = {}
        for index, result in enumerate(results):
            infos = self._add_info(infos, result[4], index)
        return (
            np.stack([r[0] for r in results]),
            np.array([r[1] for r in results], dtype=np.float64),
            np.array([r[2] for r in results], dtype=np.bool_),
            np.array([r[3] for r in results], dtype=np.bool_),
            infos,
        )

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the workers (each closes its env) and close env 0."""
        if self._closed:
            return
        self._closed = True
        for pipe in self._pipes:
            try:
                pipe.send(("close", None))
            except OSError:  # the worker is gone already
                pass
        for process in self._processes:
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
                process.join(timeout=1.0)
        for pipe in self._pipes:
            pipe.close()
        if hasattr(self, "env"):
            self.env.close()

    def _send(self, command: str, data: list[Any]) -> None:
        if self._closed:
            raise PolicyError("the vector env is closed")
        actions = self._actions if command == "step" else None
        for index, (pipe, item) in enumerate(zip(self._pipes, data, strict=True), start=1):
            try:
                if _fits(item, actions):
                    pipe.send_bytes(_RAW_STEP + item.tobytes())
                else:
                    pipe.send((command, item))
            except OSError as error:
                raise self._died(index, error) from None

    def _local(self, call: Callable[[], Any]) -> Any:
        """``call()`` on env 0; an exception is raised after the workers have answered."""
        try:
            return call()
        except Exception:
            self._receive(check=False)
            raise

    def _receive(self, check: bool = True) -> list[Any]:
        """Every worker's answer to the last command, in env order; raises the first error."""
        answers = []
        for index, pipe in enumerate(self._pipes, start=1):
            try:
                _wait_readable(pipe, self.spin)
                message = pipe.recv_bytes()
                status, payload = ForkingPickler.loads(message)  # ignores the bytes after the pickle
                if status == "ok_obs" and self._observations is not None:  # the observation's bytes end it
                    dtype, shape = self._observations
                    size = dtype.itemsize * math.prod(shape)
                    obs = np.frombuffer(message, dtype, offset=len(message) - size).reshape(shape)
                    status, payload = "ok", (obs, *payload)
                answers.append((status, payload))
            except (EOFError, OSError) as error:
                raise self._died(index, error) from None
        for index, (status, payload) in enumerate(answers, start=1):
            if check and status == "error":
                message, worker_traceback = payload
                raise PolicyError(
                    f"env {index} (in its worker process) raised {message}:\n{worker_traceback}"
                )
        return [payload for _, payload in answers]

    def _died(self, index: int, error: BaseException) -> PolicyError:
        process = self._processes[index - 1]
        process.join(timeout=1.0)
        return PolicyError(
            f"the worker process of env {index} is gone (exit code {process.exitcode}, {error!r}); "
            "see its output above, then make the vector env again"
        )


def make_vector_env(
    make_env: EnvFactory,
    num_envs: int,
    *,
    info_keys: Sequence[str] | None = None,
    context: str | None = None,
) -> InlineVectorEnv:
    """``num_envs`` envs from ``make_env`` as training steps them (:class:`InlineVectorEnv`).

    Args:
        make_env: makes one env (in this process for env 0, in a worker for the others; it must
            pickle under ``context``).
        num_envs: number of envs, >= 1; ``num_envs - 1`` worker processes.
        info_keys: the ``info`` entries to pass on (e.g. ``("is_success",)``, all training reads);
            None passes all. Each entry crosses a pipe and is gathered into arrays here on every step.
        context: multiprocessing start method (``fork``, ``forkserver``, ``spawn``); None is
            Python's default.

    Raises:
        InvalidConfig: for ``num_envs < 1``.
    """
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise InvalidConfig(f"num_envs must be a positive int, got {num_envs!r}")
    factory = make_env if info_keys is None else KeepInfoFactory(make_env, tuple(info_keys))
    return InlineVectorEnv([factory] * num_envs, context=context)
