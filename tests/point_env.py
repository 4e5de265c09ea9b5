"""A small stand-in for the task env with the same spaces: move a point to a target in a 2-D square.

Observation (4, 84, 84) uint8: channel 0 draws the point, channel 1 the target, channel 2 both,
channel 3 the square's border. Action Box(-1, 1, (3,)): the first two components move the point by
up to ``STEP`` per step; the third is ignored. The dense reward pays the progress toward the target.
Reaching the target (within ``REACH``) terminates
with success; leaving the square terminates with a penalty; ``MAX_STEPS`` truncates.

Importing this module registers ``PointTarget-v0`` and ``PointTargetKilled-v0``; the latter kills
its own process with SIGKILL at the step number in the environment variable ``POINT_ENV_KILL_AT``
(a training run killed mid-epoch, for resume tests). ``reset(options={"start_near_probability": p})``
starts later episodes on the target with chance p, as the task's curriculum starts them near the cube.
"""

from __future__ import annotations

import os
import signal
from typing import Any

import gymnasium as gym
import numpy as np

STEP = 0.25
REACH = 0.2
MAX_STEPS = 20
SIZE = 84
KILL_ENV_VAR = "POINT_ENV_KILL_AT"


class PointTargetEnv(gym.Env):
    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        reward_mode: str = "dense",
        obs_mode: str = "rgbd",
        fixed_target: bool = False,
        killable: bool = False,
    ) -> None:
        if reward_mode not in ("dense", "sparse", "hierarchical", "hierarchical_once"):
            raise ValueError(f"unknown reward_mode {reward_mode!r}")
        self.reward_mode = reward_mode
        self.obs_mode = obs_mode
        self.fixed_target = fixed_target
        self.observation_space = gym.spaces.Box(0, 255, (4, SIZE, SIZE), dtype=np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.point = np.zeros(2)
        self.target = np.zeros(2)
        self.steps = 0
        self.total_steps = 0
        self.start_near = 0.0
        """Chance of a near start (the point on the target), set by reset's ``start_near_probability``."""
        kill = os.environ.get(KILL_ENV_VAR) if killable else None
        self.kill_at = int(kill) if kill else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.point = self.np_random.uniform(-0.7, 0.7, size=2)
        self.target = np.zeros(2) if self.fixed_target else self.np_random.uniform(-0.7, 0.7, size=2)
        if options and "start_near_probability" in options:
            self.start_near = float(options["start_near_probability"])
        if self.start_near > 0 and self.np_random.random() < self.start_near:
            self.point = self.target.copy()  # as the task's near start: the target one step away
        self.steps = 0
        return self._obs(), {"dis": self._dis()}

    def step(self, action):
        self.total_steps += 1
        if self.kill_at is not None and self.total_steps >= self.kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        before = self._dis()
        self.point = self.point + STEP * action[:2]
        self.steps += 1
        dis = self._dis()
        reached = dis <= REACH
        outside = bool(np.any(np.abs(self.point) > 1.0))
        terminated = reached or outside
        truncated = not terminated and self.steps >= MAX_STEPS
        bonus = 5.0 if reached else 0.0
        if self.reward_mode == "dense":
            reward = 4.0 * (before - dis) + bonus
        elif self.reward_mode == "sparse":
            reward = bonus
        else:
            reward = bonus or (0.5 if dis <= 2 * REACH else 0.0)
        if outside:
            reward -= 2.0
        elif truncated:
            reward -= 0.5
        info = {"dis": dis, "is_success": bool(reached)}
        return self._obs(), float(reward), terminated, truncated, info

    def _dis(self) -> float:
        return float(np.linalg.norm(self.point - self.target))

    def _obs(self) -> np.ndarray:
        obs = np.zeros((4, SIZE, SIZE), dtype=np.uint8)
        for channel, position in ((0, self.point), (1, self.target)):
            col, row = np.clip(((position + 1.0) / 2.0 * (SIZE - 1)).round().astype(int), 0, SIZE - 1)
            obs[channel, max(row - 3, 0) : row + 4, max(col - 3, 0) : col + 4] = 255
        obs[2] = np.maximum(obs[0], obs[1])
        obs[3, [0, -1], :] = 128
        obs[3, :, [0, -1]] = 128
        return obs


gym.register("PointTarget-v0", entry_point="point_env:PointTargetEnv")
gym.register("PointTargetFixed-v0", entry_point="point_env:PointTargetEnv", kwargs={"fixed_target": True})
gym.register("PointTargetKilled-v0", entry_point="point_env:PointTargetEnv", kwargs={"killable": True})
