"""Per-env rollouts: each env collects its share of an epoch in its own process, with its own policy.

In a lockstep rollout every step waits for the slowest env before the one batched policy step; a
step that reaches the cube simulates the whole grasp (close, lift, hold: some 50 control periods),
and the other envs wait it out. Here each env runs all its steps at once with a copy of the actor
and critic, so one env's grasp overlaps the others' steps.

The numbers are the lockstep ones, bit for bit: each env's copy computes its row of the batched
policy step (``ActorCritic.step_row``) and draws the same noise from the same generator state. The
trainer then goes through the steps in order, as a lockstep rollout would have made them
(tests/test_policy_rollout.py checks the equality).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from numpy.typing import NDArray

from stack.policy.config import NetworkConfig
from stack.policy.networks import ActorCritic
from stack.policy.vector import step_and_reset


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One env's steps of an epoch, in order (T steps)."""

    obs: NDArray[np.uint8]
    """(T, 4, 84, 84): the observation each action was chosen on."""
    action: NDArray[np.float32]
    """(T, act_dim): the sampled actions (the env got them clipped to [-1, 1])."""
    value: NDArray[np.float32]
    """(T,): the critic's value of each observation."""
    logp: NDArray[np.float32]
    """(T,): the log-probability of each action."""
    reward: NDArray[np.float64]
    """(T,)"""
    terminated: NDArray[np.bool_]
    """(T,): the episode ended in a terminal state at this step."""
    truncated: NDArray[np.bool_]
    """(T,): the episode was cut off at this step."""
    success: NDArray[np.bool_]
    """(T,): ``info["is_success"]`` where an episode ended."""
    final_obs: dict[int, NDArray[np.uint8]]
    """Step -> the last observation of the episode that ended there."""
    last_obs: NDArray[np.uint8]
    """(4, 84, 84): the observation after the last step."""


@dataclass(frozen=True, eq=False)
class PolicyCopy:
    """What a worker needs to act as the trainer's policy: the networks' weights and the sampler state."""

    obs_shape: tuple[int, ...]
    act_dim: int
    net: NetworkConfig
    weights: dict[str, NDArray[Any]]
    sampler_state: NDArray[np.uint8]

    @classmethod
    def of(cls, ac: ActorCritic, sampler: torch.Generator) -> PolicyCopy:
        """A copy of ``ac`` and of ``sampler``'s state (NumPy arrays, which pickle plainly)."""
        weights = {name: value.detach().numpy().copy() for name, value in ac.state_dict().items()}
        return cls(ac.obs_shape, ac.act_dim, ac.cfg, weights, sampler.get_state().numpy().copy())

    def build(self) -> tuple[ActorCritic, torch.Generator]:
        """The actor-critic (in eval mode) and a generator in the copied state."""
        ac = ActorCritic(self.obs_shape, self.act_dim, self.net)
        ac.load_state_dict({name: torch.from_numpy(value) for name, value in self.weights.items()})
        ac.eval()
        sampler = torch.Generator()
        sampler.set_state(torch.from_numpy(self.sampler_state))
        return ac, sampler


def collect(
    env: gym.Env,
    ac: ActorCritic,
    sampler: torch.Generator,
    *,
    steps: int,
    index: int,
    num_envs: int,
    seed: int,
    options: dict[str, Any] | None,
    on_step: Callable[[], None] | None = None,
) -> Trajectory:
    """Reset ``env`` with ``seed`` and ``options``, then take ``steps`` steps with ``ac``'s samples.

    ``env`` is env ``index`` of ``num_envs``; an episode that ends is reset at once, as the vector
    env's workers do it (``step_and_reset``). ``sampler`` advances as the batched step's would.
    """
    obs, _ = env.reset(seed=seed, options=options)
    obs = np.asarray(obs)
    observations = np.empty((steps, *obs.shape), dtype=obs.dtype)
    actions = np.empty((steps, ac.act_dim), dtype=np.float32)
    values = np.empty(steps, dtype=np.float32)
    logps = np.empty(steps, dtype=np.float32)
    rewards = np.zeros(steps, dtype=np.float64)
    terminated = np.zeros(steps, dtype=np.bool_)
    truncated = np.zeros(steps, dtype=np.bool_)
    success = np.zeros(steps, dtype=np.bool_)
    final_obs: dict[int, NDArray[np.uint8]] = {}
    for t in range(steps):
        observations[t] = obs
        action, value, logp = ac.step_row(torch.from_numpy(observations[t]), sampler, index, num_envs)
        actions[t] = action.numpy()
        values[t] = value.item()
        logps[t] = logp.item()
        next_obs, reward, terminated[t], truncated[t], info = step_and_reset(
            env, np.clip(actions[t], -1.0, 1.0)
        )
        rewards[t] = float(reward)
        if terminated[t] or truncated[t]:
            final_obs[t] = np.asarray(info["final_obs"])
            success[t] = bool(info["final_info"].get("is_success", False))
        obs = np.asarray(next_obs)
        if on_step is not None:
            on_step()
    return Trajectory(
        observations, actions, values, logps, rewards, terminated, truncated, success, final_obs, obs
    )


def collect_with_copy(env: gym.Env, policy: PolicyCopy, threads: int, **kwargs: Any) -> Trajectory:
    """:func:`collect` in a worker process: with the copied policy, on ``threads`` torch threads."""
    torch.set_num_threads(threads)
    ac, sampler = policy.build()
    return collect(env, ac, sampler, **kwargs)
