"""Errors of the perception library."""


class PerceptionError(Exception):
    """A frame, camera model or configuration is unusable; the message names the problem and the fix."""
