"""Errors of the differential IK; every one derives from :class:`IkError`."""


class IkError(Exception):
    """Root of the IK's errors; the message names the problem and how to fix it."""


class InvalidInput(IkError, ValueError):
    """A joint state or Cartesian step has the wrong shape or holds NaN or infinity."""


class UnknownBackend(IkError, KeyError):
    """A QP backend name is not in the registry; the message lists the known names."""

    def __str__(self) -> str:
        # KeyError would quote the message; show it as written.
        return str(self.args[0]) if self.args else ""


class BackendUnavailable(IkError):
    """A registered QP backend cannot be loaded on this machine; the message says what to install."""


class KinematicsError(IkError):
    """The robot model does not have the joints or frame the IK needs."""


class InvalidConfig(IkError, ValueError):
    """An :class:`~stack.ik_qp.config.IkConfig` field is out of range."""
