"""A small damped-least-squares IK for the TCP, for the home pose and the scripted grasp.

This is the simulator's own helper (Pinocchio on the project's URDF), not the controller's IK:
the policy's path goes through ``stack.ik_qp``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from stack.robot.dh import JOINT_LIMITS
from stack.robot.urdf import ARM_URDF, read_urdf


def down_rotation(yaw: float) -> NDArray[np.float64]:
    """TCP orientation (3, 3) with the tool axis (z) pointing down and the flange x at ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class IkSolution:
    """Result of ``TcpIk.solve``."""

    positions: NDArray[np.float64]
    """Arm joint positions (6,) [rad]."""
    error: float
    """Norm of the final pose error (position [m] and rotation [rad] stacked)."""
    converged: bool
    """Whether ``error`` fell below the tolerance."""


class TcpIk:
    """Damped least squares on the ``tcp`` frame, within the D-H joint ranges."""

    def __init__(self, damping: float = 1e-3, tolerance: float = 1e-6, max_iterations: int = 300) -> None:
        read_urdf(ARM_URDF)
        self.model = pin.buildModelFromUrdf(str(ARM_URDF))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId("tcp")
        self.damping = damping
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.seed = np.array([0.0, -0.49, 1.27, 0.0, -0.78, 0.0])
        """Starting guess (6,) [rad]: an elbow-up pose with the gripper down over the table."""

    def forward(self, positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """TCP pose (4, 4) in the world at arm joint positions (6,) [rad]."""
        q = np.zeros(self.model.nq)
        q[:6] = positions
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.asarray(self.data.oMf[self.frame].homogeneous)

    def solve(
        self,
        position: NDArray[np.float64],
        rotation: NDArray[np.float64],
        start: NDArray[np.float64] | None = None,
    ) -> IkSolution:
        """Joint positions that put the TCP at ``position`` (3,) [m] with ``rotation`` (3, 3)."""
        q = np.zeros(self.model.nq)
        q[:6] = self.seed if start is None else start
        error = np.inf
        for _ in range(self.max_iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self.frame]
            residual = np.concatenate(
                (position - current.translation, pin.log3(rotation @ current.rotation.T))
            )
            error = float(np.linalg.norm(residual))
            if error < self.tolerance:
                break
            jacobian = pin.computeFrameJacobian(
                self.model, self.data, q, self.frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )[:, :6]
            step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + self.damping * np.eye(6), residual)
            # Short steps keep the iteration on one branch of the arm's solutions.
            step *= min(1.0, 0.5 / max(np.abs(step).max(), 1e-12))
            q[:6] = np.clip(q[:6] + step, -JOINT_LIMITS, JOINT_LIMITS)
        return IkSolution(positions=q[:6].copy(), error=error, converged=error < 1e-4)
