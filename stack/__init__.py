"""Sim-to-real arm controller stack: DART physics, OSMesa camera, QP IK, PPO CNN policy, Zenoh bus.

Importing ``stack`` registers the task environment with Gymnasium as ``stack/ArmGrasp-v0``
(``gymnasium.make("stack/ArmGrasp-v0", reward_mode="sparse")``); the environment's module, and
with it the simulator, loads only when an environment is made.
"""

import gymnasium

ENV_ID = "stack/ArmGrasp-v0"
"""Gymnasium id of the task environment, ``stack.policy.env.ArmGraspEnv``."""

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="stack.policy.env:ArmGraspEnv")
