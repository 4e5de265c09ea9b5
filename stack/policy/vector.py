"""Vector environments as training steps them.

:class:`InlineVectorEnv` steps its first env in this process while the others step in worker
processes: on the 2-core machine two envs then keep both cores busy, where gymnasium's
``AsyncVectorEnv`` (a worker per env) also wakes a third, waiting process on every step and
spends part of each step's time on the pipes and on waking the workers (``python bench/env.py``
runs both). Its steps are gymnasium's same-step autoreset, the observations, rewards, ends and
infos the same as ``AsyncVectorEnv``'s (tests/test_policy_vector.py). ``call_each`` runs a function
on every env in the env's own process, all at once (a whole rollout, ``stack.policy.rollout``).

A step crosses to a worker and back through a block of shared memory per worker: the action and
the observation as raw bytes when they are arrays of the env's Box spaces, the rest of the
answer pickled, and a semaphore each way that both sides poll for ``spin`` seconds before they
block. Anything that does not fit (another command, a big info) takes the worker's pipe.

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


def step_and_reset(env: gym.Env, action: Any) -> StepResult:
    """One step; an episode that ends is reset at once, as gymnasium's same-step autoreset does."""
    obs, reward, terminated, truncated, info = env.step(action)
    if terminated or truncated:
        reset_obs, reset_info = env.reset()
        info = {"final_info": info, "final_obs": obs, **reset_info}
        obs = reset_obs
    return obs, reward, terminated, truncated, info


SPIN = 0.002
"""Seconds a side polls for the other's answer before the wait blocks. A blocked process's core may
sleep, and waking it costs tens of microseconds on a virtual machine; a vector step waits about a
millisecond."""

_POLL = 0.5
"""Seconds a blocked wait sleeps before it checks that the other side is still there."""


def _wait(semaphore: Any, spin: float, alive: Callable[[], bool]) -> bool:
    """Take ``semaphore``: polled for ``spin`` [s], then blocking; False once ``alive()`` is False."""
    deadline = time.perf_counter() + spin
    while not semaphore.acquire(False):
        if time.perf_counter() > deadline:
            while not semaphore.acquire(timeout=_POLL):
                if not alive():
                    return False
            return True
    return True


def _array_layout(space: gym.Space[Any]) -> tuple[np.dtype[Any], tuple[int, ...]] | None:
    """(dtype, shape) of a Box space, whose arrays cross as raw bytes; None for other spaces."""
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


_STEP, _PIPE = 1, 2
"""What a worker is woken for: a step whose action is in shared memory, or a message on its pipe."""
_ON_PIPE = -1
"""Answer length that says the answer is on the pipe (it did not fit the shared block)."""


class _Channel:
    """One worker's block of shared memory, read and written as NumPy views by both sides.

    Layout: command (int64), answer length (int64), the action's bytes, the observation's bytes,
    then room for a pickled answer. Made before the worker starts (it inherits the block).
    """

    def __init__(self, ctx: Any, action: tuple[np.dtype[Any], tuple[int, ...]] | None, obs: Any) -> None:
        self.action_layout, self.obs_layout = action, obs
        self.action_bytes = _nbytes(action)
        self.obs_bytes = _nbytes(obs)
        self.room = 2 * self.obs_bytes + 65536  # a reset's info, a final observation and info
        self.block = ctx.RawArray("B", 16 + self.action_bytes + self.obs_bytes + self.room)
        self.go, self.done = ctx.Semaphore(0), ctx.Semaphore(0)

    def views(self) -> tuple[NDArray[np.int64], NDArray[Any] | None, NDArray[Any] | None, memoryview]:
        """(command and answer length, action, observation, answer room): views of the block."""
        raw = np.frombuffer(self.block, np.uint8)
        head = raw[:16].view(np.int64)
        at = 16
        action = obs = None
        if self.action_layout is not None:
            dtype, shape = self.action_layout
            action = raw[at : at + self.action_bytes].view(dtype).reshape(shape)
        at += self.action_bytes
        if self.obs_layout is not None:
            dtype, shape = self.obs_layout
            obs = raw[at : at + self.obs_bytes].view(dtype).reshape(shape)
        at += self.obs_bytes
        return head, action, obs, memoryview(self.block).cast("B")[at:]


@dataclass(frozen=True)
class _Worker:
    """A worker process as the parent reaches it: its pipe, and its channel with the block's views."""

    process: multiprocessing.process.BaseProcess
    pipe: Connection
    channel: _Channel
    head: NDArray[np.int64]
    """Command, answer length."""
    action: NDArray[Any] | None
    obs: NDArray[Any] | None
    room: memoryview
    """Room for a pickled answer."""


def _raised(index: int, error: tuple[str, str]) -> PolicyError:
    """The error of a worker's ``("error", (message, traceback))`` answer."""
    message, worker_traceback = error
    return PolicyError(f"env {index} (in its worker process) raised {message}:\n{worker_traceback}")


def _nbytes(layout: tuple[np.dtype[Any], tuple[int, ...]] | None) -> int:
    return 0 if layout is None else layout[0].itemsize * math.prod(layout[1])


def _worker(
    make_env: CloudpickleWrapper, pipe: Connection, parent_end: Connection, channel: _Channel, spin: float
) -> None:
    """Serve steps through ``channel``, and resets, calls and the close through ``pipe``.

    The pipe's commands: ``("reset", (seed, options))``, ``("call", fn)`` (answers ``fn(env)``),
    ``("close", None)``. Woken by ``channel.go``: for ``_STEP`` the action is in the block; for
    ``_PIPE`` the command waits on the pipe. The answer goes in the block (``("ok_obs", (reward,
    terminated, truncated, info))`` with the observation in its place, or any ``(status, payload)``
    pickled), or on the pipe when it does not fit, and ``channel.done`` says it is there.
    """
    parent_end.close()
    head, action_view, obs_view, room = channel.views()
    parent = multiprocessing.parent_process()
    parent_alive = parent.is_alive if parent is not None else lambda: True
    env: gym.Env | None = None
    try:
        try:
            env = make_env()
        except Exception as error:  # The env could not be made (a missing file too): say why, then stop.
            pipe.send(("error", (repr(error), traceback.format_exc())))
            return
        pipe.send(("ok", (env.observation_space, env.action_space, env.metadata)))
        while _wait(channel.go, spin, parent_alive):
            data: Any
            if head[0] == _STEP and action_view is not None:
                command, data = "step", action_view.copy()
            else:
                command, data = pipe.recv()
            try:
                if command == "step":
                    result: Any = step_and_reset(env, data)
                elif command == "reset":
                    seed, options = data
                    result = env.reset(seed=seed, options=options)
                elif command == "call":
                    result = data(env)
                elif command == "close":
                    break
                else:
                    raise PolicyError(f"unknown vector env command {command!r}")
                if command == "step" and obs_view is not None and _fits(result[0], channel.obs_layout):
                    obs_view[...] = result[0]
                    answer = ForkingPickler.dumps(("ok_obs", result[1:]))
                else:
                    answer = ForkingPickler.dumps(("ok", result))
            except Exception as error:  # Reported to the parent, which raises it.
                answer = ForkingPickler.dumps(("error", (repr(error), traceback.format_exc())))
            if len(answer) <= len(room):
                room[: len(answer)] = answer
                head[1] = len(answer)
                channel.done.release()
            else:  # said first: the parent must be reading before the pipe fills
                head[1] = _ON_PIPE
                channel.done.release()
                pipe.send_bytes(answer)
    except (KeyboardInterrupt, EOFError, OSError):  # the parent has gone, or stops us: nobody to tell
        pass
    except Exception as error:  # Anything else: say why, then stop.
        pipe.send(("error", (repr(error), traceback.format_exc())))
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
        spin: seconds each side polls for the other's answer before it blocks (see :data:`SPIN`);
            0 blocks at once.
    """

    def __init__(self, env_fns: Sequence[EnvFactory], context: str | None = None, spin: float = SPIN) -> None:
        if not env_fns:
            raise InvalidConfig("InlineVectorEnv needs at least one env factory")
        self.num_envs = len(env_fns)
        self.spin = spin
        self._closed = False
        self._workers: list[_Worker] = []
        """The worker of env i at i - 1."""
        # Env 0 first: its spaces size the workers' shared blocks.
        self.env = env_fns[0]()
        self.single_observation_space = self.env.observation_space
        self.single_action_space = self.env.action_space
        self._actions = _array_layout(self.single_action_space)
        self._observations = _array_layout(self.single_observation_space)
        ctx: Any = multiprocessing.get_context(context)  # typeshed's BaseContext lacks Process
        try:
            for index, make_env in enumerate(env_fns[1:], start=1):
                channel = _Channel(ctx, self._actions, self._observations)
                parent_end, child_end = ctx.Pipe()
                process = ctx.Process(
                    target=_worker,
                    name=f"InlineVectorEnv-worker-{index}",
                    args=(CloudpickleWrapper(make_env), child_end, parent_end, channel, spin),
                    daemon=True,
                )
                process.start()
                child_end.close()
                self._workers.append(_Worker(process, parent_end, channel, *channel.views()))
            for index in range(1, self.num_envs):
                status, payload = self._read_pipe(index)
                if status == "error":
                    raise _raised(index, payload)
                observation_space, action_space, _ = payload
                if observation_space != self.env.observation_space or action_space != self.env.action_space:
                    raise InvalidConfig(
                        f"env {index} has spaces {observation_space}, {action_space}; env 0 has "
                        f"{self.env.observation_space}, {self.env.action_space}: all envs must match"
                    )
        except BaseException:
            self.close()
            raise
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
        local = self._local(lambda: step_and_reset(self.env, actions[0]))
        rows = None
        if _fits(local[0], self._observations):  # the batch is filled in place, env 0's row first
            assert self._observations is not None
            dtype, shape = self._observations
            batch = np.empty((self.num_envs, *shape), dtype)
            batch[0] = local[0]
            rows = list(batch)
        results = [local, *self._receive(rows=rows)]
        if rows is not None:
            for row, result in zip(rows[1:], results[1:], strict=True):
                if result[0] is not row:  # an observation that came pickled
                    row[...] = result[0]
        infos: dict[str, Any] = {}
        for index, result in enumerate(results):
            infos = self._add_info(infos, result[4], index)
        return (
            batch if rows is not None else np.stack([r[0] for r in results]),
            np.array([r[1] for r in results], dtype=np.float64),
            np.array([r[2] for r in results], dtype=np.bool_),
            np.array([r[3] for r in results], dtype=np.bool_),
            infos,
        )

    def call_each(self, calls: Sequence[Callable[[gym.Env], Any]]) -> list[Any]:
        """``calls[i](env i)`` for every env at once: the first here, the others in their workers.

        For work of many steps that needs nothing from this process meanwhile (a whole rollout):
        each worker answers when its call returns. ``calls[1:]`` must pickle (module-level
        functions, ``functools.partial`` of them); their results come back pickled, on the pipe
        when they do not fit the shared block. The envs are left as the calls leave them.
        """
        if len(calls) != self.num_envs:
            raise InvalidConfig(f"{len(calls)} calls for {self.num_envs} envs")
        self._send("call", list(calls[1:]))
        return [self._local(lambda: calls[0](self.env)), *self._receive()]

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the workers (each closes its env) and close env 0."""
        if self._closed:
            return
        self._closed = True
        for worker in self._workers:
            worker.head[0] = _PIPE
            worker.channel.go.release()
            try:
                worker.pipe.send(("close", None))
            except OSError:  # the worker is gone already
                pass
        for worker in self._workers:
            worker.process.join(timeout=5.0)
            if worker.process.is_alive():
                worker.process.terminate()
                worker.process.join(timeout=1.0)
            worker.pipe.close()
        if hasattr(self, "env"):
            self.env.close()

    def _send(self, command: str, data: list[Any]) -> None:
        if self._closed:
            raise PolicyError("the vector env is closed")
        actions = self._actions if command == "step" else None
        for index, (worker, item) in enumerate(zip(self._workers, data, strict=True), start=1):
            if worker.action is not None and _fits(item, actions):
                worker.action[...] = item
                worker.head[0] = _STEP
                worker.channel.go.release()
                continue
            worker.head[0] = _PIPE
            worker.channel.go.release()  # first: the worker must be reading before the pipe fills
            try:
                worker.pipe.send((command, item))
            except OSError as error:
                raise self._died(index, error) from None

    def _local(self, call: Callable[[], Any]) -> Any:
        """``call()`` on env 0; an exception is raised after the workers have answered."""
        try:
            return call()
        except Exception:
            self._receive(check=False)
            raise

    def _receive(self, check: bool = True, rows: list[NDArray[Any]] | None = None) -> list[Any]:
        """Every worker's answer to the last command, in env order; raises the first error.

        ``rows``: the step's batch, whose row i takes env i's observation from the shared block.
        """
        answers = []
        for index, worker in enumerate(self._workers, start=1):
            if not _wait(worker.channel.done, self.spin, worker.process.is_alive):
                raise self._died(index, EOFError("no answer"))
            size = int(worker.head[1])
            if size == _ON_PIPE:
                status, payload = self._read_pipe(index)
            else:
                status, payload = ForkingPickler.loads(worker.room[:size])
            if status == "ok_obs" and worker.obs is not None:  # the observation is in the block
                if rows is not None:
                    row = rows[index]
                    row[...] = worker.obs
                else:
                    row = worker.obs.copy()
                status, payload = "ok", (row, *payload)
            answers.append((status, payload))
        for index, (status, payload) in enumerate(answers, start=1):
            if check and status == "error":
                raise _raised(index, payload)
        return [payload for _, payload in answers]

    def _read_pipe(self, index: int) -> tuple[str, Any]:
        """The next message on env ``index``'s pipe."""
        try:
            status, payload = self._workers[index - 1].pipe.recv()
        except (EOFError, OSError) as error:
            raise self._died(index, error) from None
        return status, payload

    def _died(self, index: int, error: BaseException) -> PolicyError:
        process = self._workers[index - 1].process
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
            None passes all. Each entry is pickled across to this process and gathered into arrays
            here on every step.
        context: multiprocessing start method (``fork``, ``forkserver``, ``spawn``); None is
            Python's default.

    Raises:
        InvalidConfig: for ``num_envs < 1``.
    """
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise InvalidConfig(f"num_envs must be a positive int, got {num_envs!r}")
    factory = make_env if info_keys is None else KeepInfoFactory(make_env, tuple(info_keys))
    return InlineVectorEnv([factory] * num_envs, context=context)
