"""Errors of the simulator and its renderer; each message says what went wrong and how to fix it."""


class SimError(Exception):
    """Root error of ``stack.sim_dart``."""


class SimConfigError(SimError, ValueError):
    """A configuration value is out of range or names something unknown."""


class GLBackendError(SimError):
    """No OpenGL backend can be loaded, or the one asked for is not available."""


class RendererError(SimError):
    """The renderer cannot draw the scene (an unsupported shape, an unreadable mesh, a GL failure)."""
