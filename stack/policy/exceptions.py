"""Errors of the policy package; every one derives from :class:`PolicyError`."""


class PolicyError(Exception):
    """Root of the policy package's errors; the message names the problem and how to fix it."""


class InvalidConfig(PolicyError, ValueError):
    """A training, PPO or network setting is out of range or unknown; the message lists what is allowed."""


class InvalidObservation(PolicyError, ValueError):
    """An observation handed to a network or a loaded policy has the wrong shape or dtype."""


class CheckpointError(PolicyError):
    """A checkpoint is missing, unreadable, of another format or does not match the run it is loaded into."""
