"""Joint position and velocity limits merged into one box on the joint step that is never empty."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stack.ik_qp.exceptions import InvalidConfig
from stack.ik_qp.kinematics import Kinematics


@dataclass(frozen=True)
class JointLimits:
    """Joint ranges, already shrunk by a margin, and joint speed limits, each of shape (n,)."""

    lower: NDArray[np.float64]
    """Lowest allowed joint position [rad]."""
    upper: NDArray[np.float64]
    """Highest allowed joint position [rad]."""
    velocity: NDArray[np.float64]
    """Largest joint speed [rad/s], > 0."""

    @classmethod
    def from_kinematics(cls, kinematics: Kinematics, margin: float = 0.0) -> JointLimits:
        """The URDF's (D-H) ranges shrunk by ``margin`` [rad] on each side, and its speed limits."""
        lower = kinematics.lower + margin
        upper = kinematics.upper - margin
        if np.any(lower > upper):
            narrowest = float(np.min(kinematics.upper - kinematics.lower)) / 2.0
            raise InvalidConfig(
                f"limit margin {margin} rad is wider than half the narrowest joint range "
                f"({narrowest:.3f} rad); use a smaller IkConfig.limit_margin"
            )
        velocity = np.array(kinematics.velocity, dtype=float)
        if np.any(velocity <= 0) or not np.isfinite(velocity).all():
            raise InvalidConfig(
                f"joint velocity limits must be finite and > 0, the URDF gives {velocity.tolist()}"
            )
        return cls(lower=lower, upper=upper, velocity=velocity)

    def box(self, q: NDArray[np.float64], dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds ``(low, high)`` on the joint step dq [rad] at ``q`` (n,) for a period ``dt`` [s].

        Inside the range: ``max(lower - q, -v dt) <= dq <= min(upper - q, v dt)``. Outside it, the box
        holds the steps of the velocity box that come closest to the range: a joint within ``v dt``
        of the range must re-enter it, one farther out moves back at full speed. So ``low <= high``
        always holds and no step ever moves a joint away from its range.
        """
        reach = self.velocity * dt
        low = np.minimum(np.maximum(self.lower - q, -reach), reach)
        high = np.maximum(np.minimum(self.upper - q, reach), -reach)
        return low, high

    def distance_outside(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """How far each joint of ``q`` (n,) lies outside its range [rad], 0 inside, shape (n,)."""
        return np.maximum(np.maximum(self.lower - q, q - self.upper), 0.0)
