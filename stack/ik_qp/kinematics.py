"""Forward kinematics and the TCP Jacobian from Pinocchio, computed once per control step."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from stack.ik_qp.exceptions import InvalidInput, KinematicsError
from stack.robot.dh import JOINT_NAMES
from stack.robot.urdf import ARM_URDF, read_urdf


def as_finite_vector(value: ArrayLike, size: int, name: str, copy: bool = False) -> NDArray[np.float64]:
    """``value`` as a float vector of shape (size,), or :class:`InvalidInput` naming what is wrong.

    With ``copy`` the result never shares memory with ``value``.
    """
    try:
        vector = np.array(value, dtype=np.float64) if copy else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InvalidInput(f"{name} must be {size} numbers, got {value!r} ({error})") from error
    if vector.shape != (size,):
        raise InvalidInput(f"{name} must have shape ({size},), got shape {vector.shape}; pass a flat vector")
    # Plain-float check: several times faster than np.isfinite(...).all() for a few numbers.
    if not all(map(math.isfinite, vector.tolist())):
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(vector))]
        raise InvalidInput(
            f"{name} holds non-finite values at {bad}: {vector.tolist()}; "
            "the caller must pass finite numbers (check the policy output or the joint reading)"
        )
    return vector


class Kinematics:
    """The arm's kinematic model: TCP pose and Jacobian in the world frame for one joint state.

    The URDF's root link ``world`` is the workspace frame. Joints other than ``arm_joints`` (the
    fingers) are locked at zero, so the model has exactly ``len(arm_joints)`` degrees of freedom.
    Call :meth:`update` once per control step; the properties read what it computed, as
    read-only arrays that the next :meth:`update` replaces (it does not overwrite them).
    """

    def __init__(
        self,
        urdf: str | Path = ARM_URDF,
        frame: str = "tcp",
        arm_joints: Sequence[str] = JOINT_NAMES,
    ) -> None:
        full = pin.buildModelFromXML(read_urdf(urdf))
        missing = [name for name in arm_joints if not full.existJointName(name)]
        if missing:
            raise KinematicsError(
                f"{urdf} has no joints {missing}; regenerate it with `python -m stack.robot.urdf`"
            )
        locked = [full.getJointId(name) for name in full.names[1:] if name not in arm_joints]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        if list(self.model.names[1:]) != list(arm_joints) or self.model.nq != len(arm_joints):
            raise KinematicsError(
                f"{urdf} must have the arm joints {list(arm_joints)} in this order, each with one degree "
                f"of freedom; the reduced model has {list(self.model.names[1:])}"
            )
        if not self.model.existFrame(frame):
            raise KinematicsError(
                f"{urdf} has no frame {frame!r}; pick one of {[f.name for f in self.model.frames]}"
            )
        self.data = self.model.createData()
        self.frame = frame
        self.frame_id = self.model.getFrameId(frame)
        self.joint_names: tuple[str, ...] = tuple(arm_joints)
        self.lower: NDArray[np.float64] = np.array(self.model.lowerPositionLimit, dtype=float)
        """Lower joint position limits from the URDF [rad], shape (n,)."""
        self.upper: NDArray[np.float64] = np.array(self.model.upperPositionLimit, dtype=float)
        """Upper joint position limits from the URDF [rad], shape (n,)."""
        self.velocity: NDArray[np.float64] = np.array(self.model.velocityLimit, dtype=float)
        """Joint speed limits from the URDF [rad/s], shape (n,)."""
        self._q: NDArray[np.float64] | None = None
        self._position = np.zeros(3)
        self._rotation = np.eye(3)
        self._jacobian = np.zeros((6, self.model.nv))

    @property
    def nq(self) -> int:
        """Number of joints the IK moves."""
        return int(self.model.nq)

    def update(self, q: ArrayLike) -> None:
        """Run forward kinematics and the frame Jacobian at ``q`` (n,) [rad], once.

        Raises:
            InvalidInput: ``q`` has the wrong shape or holds NaN or infinity.

        """
        q_array = as_finite_vector(q, self.model.nq, "q", copy=True)
        q_array.setflags(write=False)
        # computeFrameJacobian runs the joint forward kinematics; the frame placement reuses it.
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, q_array, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        placement = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        position, rotation = placement.translation, placement.rotation
        for array in (jacobian, position, rotation):
            array.setflags(write=False)
        self._q = q_array
        self._jacobian = jacobian
        self._position = position
        self._rotation = rotation

    def _checked(self) -> None:
        if self._q is None:
            raise KinematicsError("Kinematics.update(q) must be called before reading the pose")

    @property
    def q(self) -> NDArray[np.float64]:
        """Joint state of the last :meth:`update` [rad], shape (n,), read-only."""
        self._checked()
        assert self._q is not None
        return self._q

    @property
    def position(self) -> NDArray[np.float64]:
        """TCP position in the world frame [m], shape (3,)."""
        self._checked()
        return self._position

    @property
    def rotation(self) -> NDArray[np.float64]:
        """TCP orientation in the world frame, shape (3, 3); column 2 is the tool axis."""
        self._checked()
        return self._rotation

    @property
    def jacobian(self) -> NDArray[np.float64]:
        """TCP Jacobian, shape (6, n): rows 0-2 linear velocity [m/rad], rows 3-5 angular [1].

        Both in world axes at the TCP origin (Pinocchio's LOCAL_WORLD_ALIGNED).
        """
        self._checked()
        return self._jacobian
