"""The grasp task for the bus's arm node: the environment's episode logic, step by step.

On the bus the nodes split what ``ArmGraspEnv.step`` does in one call: the policy node picks the
move, the IK node turns it into joint set-points, and the arm node sends them and steps the
simulator. After each step the arm node asks this task how the episode stands, which is judged by
the same environment code (``ArmGraspEnv.judge`` and ``ArmGraspEnv.grasp``), so an episode on the
bus ends where the same episode ends in one process.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

from stack.drivers.interface import JointState
from stack.policy.env import ArmGraspEnv, EnvConfig, GraspResult
from stack.policy.rewards import StepOutcome


class GraspTask:
    """Episode logic of ``stack/ArmGrasp-v0`` over a driver that the arm node steps.

    A ``stack.bus.arm_node.DrivingTask``: the grasp after a reach runs within that step in
    lockstep, and a control period per tick in real time (``paced``), where the node publishes
    the states of the close, lift and hold as they happen and the emergency stop ends the grasp.
    Both run the same periods (``ArmGraspEnv.grasp_periods``), so both grasp alike.
    """

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.env = ArmGraspEnv(config)
        self.steps = 0
        self.paced = False
        """Whether the grasp runs a control period per ``after_step`` (set by the arm node)."""
        self._grasp: Generator[None, None, GraspResult] | None = None
        self._reached: dict[str, Any] = {}

    @property
    def driver(self) -> Any:
        """The simulator the arm node drives (the environment's own)."""
        return self.env.sim

    @property
    def driving(self) -> bool:
        """Whether a paced grasp is under way: it sends the set-points, the node only steps."""
        return self._grasp is not None

    def reset(self, seed: int | None) -> dict[str, Any]:
        """Start the episode the environment starts from ``seed``; returns the target [m, world]."""
        self._stop_grasp()
        _, info = self.env.reset(seed=seed)
        self.steps = 0
        target = self.env.sim.object_pose()[:3, 3]
        return {"target": [float(v) for v in target], "dis": float(info["dis"])}

    def after_step(self, state: JointState) -> dict[str, Any] | None:
        """After a control step: None while the episode runs, else how it ended (grasping on reach)."""
        if self._grasp is not None:
            return self._grasp_period()
        self.steps += 1
        outcome, tcp, dis = self.env.judge(self.steps)
        if outcome is StepOutcome.RUNNING:
            return None
        result: dict[str, Any] = {"outcome": outcome.value, "dis": dis}
        result["tcp"] = [float(v) for v in tcp]
        if outcome is not StepOutcome.REACHED:
            return result | {"success": False}
        if not self.paced:
            return _grasped(result, self.env.grasp())
        self._reached = result
        self._grasp = self.env.grasp_periods()
        return self._grasp_period()  # sends the closing set-point; the next ticks step the grasp

    def abort(self, reason: str) -> dict[str, Any]:
        """End a paced grasp now (the arm node holds the arm where it is): an unsuccessful episode."""
        self._stop_grasp()
        return self._reached | {"success": False, "aborted": reason}

    def _grasp_period(self) -> dict[str, Any] | None:
        """Run the grasp up to its next step: None, or when it has ended, the episode's info."""
        assert self._grasp is not None
        try:
            next(self._grasp)
        except StopIteration as done:
            self._grasp = None
            return _grasped(self._reached, done.value)
        return None

    def _stop_grasp(self) -> None:
        if self._grasp is not None:
            self._grasp.close()
            self._grasp = None


def _grasped(reached: dict[str, Any], grasp: GraspResult) -> dict[str, Any]:
    """The info of an episode that reached the target (``reached``) and then grasped."""
    return reached | {"success": grasp.success, "lift": grasp.lift, "held": grasp.held}
