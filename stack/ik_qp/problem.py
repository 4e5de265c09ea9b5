"""Build the QP of one IK step, apart from solving it.

Decision variable: the joint step dq (n,) [rad]. Cost (halved, as QP solvers take it)::

    1/2 |J_p dq - dx|^2 + w/2 |P_perp J_w dq - e|^2 + lambda/2 |dq|^2
    = 1/2 dq' H dq + c' dq + const

with J_p, J_w the linear and angular rows of the TCP Jacobian, dx the Cartesian step [m], e the
rotation [rad] that turns the tool axis onto the wanted direction, and P_perp the projection that
drops rotations about the tool axis (they do not change where the gripper points). Bounds: the
merged joint box of :class:`~stack.ik_qp.limits.JointLimits`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import qpsolvers
from numpy.typing import NDArray

from stack.ik_qp.config import IkConfig
from stack.ik_qp.kinematics import Kinematics
from stack.ik_qp.limits import JointLimits
from stack.robot.scene import Workspace


@dataclass(frozen=True)
class IkProblem:
    """The QP ``min 1/2 dq' H dq + c' dq  s.t.  lower <= dq <= upper`` of one step."""

    hessian: NDArray[np.float64]
    """H, shape (n, n), symmetric positive definite."""
    gradient: NDArray[np.float64]
    """c, shape (n,)."""
    lower: NDArray[np.float64]
    """Lower bound on dq [rad], shape (n,)."""
    upper: NDArray[np.float64]
    """Upper bound on dq [rad], shape (n,); ``lower <= upper`` always."""
    dx: NDArray[np.float64]
    """Cartesian step the position task asks for, after clipping [m], shape (3,)."""
    orientation_error: NDArray[np.float64]
    """Rotation that the orientation task asks for (clipped), world frame [rad], shape (3,)."""
    tilt: float
    """Angle between the tool axis and the wanted direction at the current q [rad]."""
    position_jacobian: NDArray[np.float64]
    """J_p, shape (3, n) [m/rad]."""

    def to_qpsolvers(self) -> qpsolvers.Problem:
        """The same QP as a ``qpsolvers.Problem`` (box as ``lb``/``ub``), to solve with any solver."""
        return qpsolvers.Problem(P=self.hessian, q=self.gradient, lb=self.lower, ub=self.upper)

    def cost(self, dq: NDArray[np.float64]) -> float:
        """Objective ``1/2 dq' H dq + c' dq`` at ``dq`` (n,)."""
        return float(0.5 * dq @ self.hessian @ dq + self.gradient @ dq)


def clip_step(
    position: NDArray[np.float64], dx: NDArray[np.float64], max_step: float, workspace: Workspace | None
) -> NDArray[np.float64]:
    """The step from ``position`` (3,) [m] that the IK aims for, given the request ``dx`` (3,) [m].

    The request is shortened to ``max_step`` [m] (keeping its direction), then the target
    ``position + dx`` is moved onto the workspace box, then shortened again (only needed when the
    TCP starts outside the box, where the projection can lengthen the step).
    """
    # Plain floats: for three numbers they are several times faster than numpy calls.
    step = _shorten(dx.tolist(), max_step)
    if workspace is not None:
        here = position.tolist()
        wanted = [p + d for p, d in zip(here, step, strict=True)]
        target = [
            min(max(w, lo), hi) for w, lo, hi in zip(wanted, workspace.low, workspace.high, strict=True)
        ]
        if target != wanted:
            step = _shorten([t - p for t, p in zip(target, here, strict=True)], max_step)
    return np.array(step)


def _shorten(vector: list[float], length: float) -> list[float]:
    # math.hypot scales internally, so huge requests (1e300) do not overflow to inf.
    norm = math.hypot(*vector)
    return [v * (length / norm) for v in vector] if norm > length else vector


def pointing_error(rotation: NDArray[np.float64], axis: tuple[float, float, float]) -> list[float]:
    """Rotation vector [rad] (3,) that turns the tool axis ``rotation[:, 2]`` onto the unit ``axis``.

    Its direction is perpendicular to both; its length is the angle between them, in [0, pi].
    """
    zx, zy, zz = rotation[:, 2].tolist()
    ax, ay, az = axis
    cross = [zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax]
    sine = math.hypot(*cross)
    cosine = zx * ax + zy * ay + zz * az
    angle = math.atan2(sine, cosine)
    if sine > 1e-12:
        return [c * (angle / sine) for c in cross]
    if cosine > 0:
        return [0.0, 0.0, 0.0]
    # Pointing exactly the wrong way: any axis perpendicular to the tool axis turns it round.
    return [math.pi * r for r in rotation[:, 0].tolist()]


def unit_axis(config: IkConfig) -> tuple[float, float, float]:
    """``config.tool_axis`` scaled to length 1."""
    x, y, z = config.tool_axis
    norm = math.hypot(x, y, z)
    return (x / norm, y / norm, z / norm)


def build_ik(
    kinematics: Kinematics, dx: NDArray[np.float64], config: IkConfig, limits: JointLimits
) -> IkProblem:
    """The QP of one step from the already updated ``kinematics`` and a finite request ``dx`` (3,) [m]."""
    step = clip_step(kinematics.position, dx, config.max_step, config.workspace)
    jacobian = kinematics.jacobian
    rotation = kinematics.rotation
    pointing = pointing_error(rotation, unit_axis(config))
    tilt = math.hypot(*pointing)
    error = _shorten(pointing, config.max_rotation_step)
    weight = math.sqrt(config.orientation_weight)
    # Rows: J_p, then sqrt(w) P_perp J_w with P_perp J_w = J_w - z (z' J_w).
    z = rotation[:, 2]
    stacked = np.empty((6, jacobian.shape[1]))
    stacked[:3] = jacobian[:3]
    angular = jacobian[3:]
    stacked[3:] = weight * (angular - z[:, None] * (z @ angular))
    target = np.array([*step.tolist(), *(weight * e for e in error)])
    hessian = stacked.T @ stacked
    hessian.flat[:: hessian.shape[0] + 1] += config.damping
    lower, upper = limits.box(kinematics.q, config.dt)
    return IkProblem(
        hessian=hessian,
        gradient=-(target @ stacked),
        lower=lower,
        upper=upper,
        dx=step,
        orientation_error=np.array(error),
        tilt=tilt,
        position_jacobian=stacked[:3],
    )
