"""The policy side: the task environment, its rewards and baselines, and PPO training.

- ``env``: ``ArmGraspEnv`` / ``EnvConfig``, the task (``stack/ArmGrasp-v0``): camera -> perception ->
  observation, action -> QP IK -> joint set-points -> physics.
- ``rewards``: the reward modes by name (``hierarchical``, ``hierarchical_once``, ``sparse``, ``dense``).
- ``baselines``: ``RandomPolicy`` and ``ScriptedPolicy`` (reaches from pixels) for evaluation.
- ``networks``, ``ppo``, ``train``, ``checkpoint``, ``config``, ``plots``: the PPO trainer.

Nothing is imported here, so ``import stack.policy.rewards`` loads neither the simulator nor torch.
"""
