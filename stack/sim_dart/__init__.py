"""The DART simulator of the arm, gripper and target, with a headless OpenGL camera renderer.

Importing the package loads neither dartpy nor OpenGL; the pieces that need them are
``stack.sim_dart.world``, ``renderer`` and ``driver`` (``SimDriver``, the simulator as an arm driver).
``stack.sim_dart.camera`` (the pinhole ``CameraModel``) is pure numpy.
"""

from stack.sim_dart.camera import CameraModel, look_at
from stack.sim_dart.config import SimConfig
from stack.sim_dart.exceptions import GLBackendError, RendererError, SimConfigError, SimError

__all__ = [
    "CameraModel",
    "GLBackendError",
    "RendererError",
    "SimConfig",
    "SimConfigError",
    "SimError",
    "look_at",
]
