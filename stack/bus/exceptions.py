"""Errors of the message bus; each message says what went wrong and how to fix it."""

from __future__ import annotations

import enum

from stack.cli import OptionError


class BusError(Exception):
    """Root error of ``stack.bus``."""


class BusConfigError(BusError, OptionError):
    """A bus option (endpoint, namespace, config file) is malformed or cannot be used."""


class ServiceError(BusError):
    """A service call (reset, status) got no reply, an error reply, or a reply that does not decode."""


class Problem(enum.Enum):
    """Why a received sample was dropped; the names are the counters' keys."""

    DECODE = "decode"
    """The payload is not valid CDR for the expected type (truncated, corrupt)."""
    TYPE = "type"
    """The payload decodes but is another kind of message (wrong encoding, names, trailing bytes)."""
    SHAPE = "shape"
    """An array has the wrong length or the image the wrong size."""
    NAN = "nan"
    """A value is NaN or infinite."""
    RANGE = "range"
    """A value is finite but outside the accepted range."""
    STALE = "stale"
    """A well-formed sample that arrived too late to be used (lockstep: for another step)."""
    HANDLER = "handler"
    """The node's own handler raised on a valid sample (a bug; logged with the traceback)."""


class MessageError(BusError):
    """A received payload was rejected; ``problem`` says which check failed."""

    def __init__(self, problem: Problem, detail: str) -> None:
        super().__init__(f"{problem.value}: {detail}")
        self.problem = problem
        self.detail = detail
