"""Errors of the robot model."""


class RobotModelError(Exception):
    """A robot description file is missing or malformed; the message names the file and the fix."""
