"""QP differential IK: a Cartesian TCP step becomes a joint step that stays within the joint limits.

Kinematics from Pinocchio on the project's URDF (frame ``tcp``), the QP built apart from the solve,
solved by a persistent OSQP problem or another backend chosen by name.
"""

from stack.ik_qp.backends import BACKENDS, BackendSolution, QpBackend, make_backend
from stack.ik_qp.config import IkConfig
from stack.ik_qp.exceptions import (
    BackendUnavailable,
    IkError,
    InvalidConfig,
    InvalidInput,
    KinematicsError,
    UnknownBackend,
)
from stack.ik_qp.kinematics import Kinematics
from stack.ik_qp.limits import JointLimits
from stack.ik_qp.problem import IkProblem, build_ik, clip_step, pointing_error
from stack.ik_qp.solve_ik import IkResult, IkSolver, IkStatus, Reach

__all__ = [
    "BACKENDS",
    "BackendSolution",
    "BackendUnavailable",
    "IkConfig",
    "IkError",
    "IkProblem",
    "IkResult",
    "IkSolver",
    "IkStatus",
    "InvalidConfig",
    "InvalidInput",
    "JointLimits",
    "Kinematics",
    "KinematicsError",
    "QpBackend",
    "Reach",
    "UnknownBackend",
    "build_ik",
    "clip_step",
    "make_backend",
    "pointing_error",
]
