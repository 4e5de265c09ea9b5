"""The grasp task for the bus's arm node: the environment's episode logic, step by step.

On the bus the nodes split what ``ArmGraspEnv.step`` does in one call: the policy node picks the
move, the IK node turns it into joint set-points, and the arm node sends them and steps the
simulator. After each step the arm node asks this task how the episode stands, which is judged by
the same environment code (``ArmGraspEnv.judge`` and ``ArmGraspEnv.grasp``), so an episode on the
bus ends where the same episode ends in one process.
"""

from __future__ import annotations

from typing import Any

from stack.drivers.interface import JointState
from stack.policy.env import ArmGraspEnv, EnvConfig
from stack.policy.rewards import StepOutcome


class GraspTask:
    """Episode logic of ``stack/ArmGrasp-v0`` over a driver that the arm node steps."""

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.env = ArmGraspEnv(config)
        self.steps = 0

    @property
    def driver(self) -> Any:
        """The simulator the arm node drives (the environment's own)."""
        return self.env.sim

    def reset(self, seed: int | None) -> dict[str, Any]:
        """Start the episode the environment starts from ``seed``; returns the target [m, world]."""
        _, info = self.env.reset(seed=seed)
        self.steps = 0
        target = self.env.sim.object_pose()[:3, 3]
        return {"target": [float(v) for v in target], "dis": float(info["dis"])}

    def after_step(self, state: JointState) -> dict[str, Any] | None:
        """After a control step: None while the episode runs, else how it ended (grasping on reach)."""
        self.steps += 1
        outcome, tcp, dis = self.env.judge(self.steps)
        if outcome is StepOutcome.RUNNING:
            return None
        result: dict[str, Any] = {"outcome": outcome.value, "dis": dis}
        result["tcp"] = [float(v) for v in tcp]
        if outcome is StepOutcome.REACHED:
            grasp = self.env.grasp()
            result.update(success=grasp.success, lift=grasp.lift, held=grasp.held)
        else:
            result["success"] = False
        return result
