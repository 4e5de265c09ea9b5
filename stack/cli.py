"""What every ``python -m`` entry point shares: quiet exits, one-line option errors, option checks.

A bus option that cannot be used (``OptionError``) ends in one line and exit 2, from any node or
tool; ``--duration`` and ``--log-level`` are checked as they are parsed. And
``python -m stack.policy.train --help | head`` (or quitting ``less`` early) closes the pipe while
the help is being written; Python then raises ``BrokenPipeError`` in the print and again in its
last flush at exit, two tracebacks for a reader that simply had enough.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Callable
from typing import NoReturn

READER_GONE = 1
"""Exit status of a command whose output's reader went away before it finished (Python's recipe)."""
USAGE = 2
"""Exit status of a command given an option it cannot use (argparse's)."""


class OptionError(Exception):
    """An option the user gave cannot be used (an endpoint, a config file).

    The message says why and what to give instead; ``run`` prints it in one line and exits with
    :data:`USAGE`.
    """


def positive_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0 (``nan`` or ``inf`` would never end a wait)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number of seconds > 0")
    return value


def log_level(text: str) -> str:
    """An argparse type: a logging level name (DEBUG, INFO, WARNING, ERROR), in any case."""
    if not isinstance(logging.getLevelName(text.upper()), int):
        raise argparse.ArgumentTypeError(f"{text!r} is not a logging level: DEBUG, INFO, WARNING or ERROR")
    return text.upper()


def silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's flush at exit succeeds after a broken pipe."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def run(main: Callable[[], int | None]) -> NoReturn:
    """Exit with ``main()``'s status, or quietly with :data:`READER_GONE` once stdout's reader has gone."""
    status: object
    try:
        try:
            status = main()
        except SystemExit as exit_:  # argparse and tyro exit this way after --help or a usage error
            status = exit_.code
        except OptionError as error:
            print(f"error: {error}", file=sys.stderr)
            status = USAGE
        sys.stdout.flush()
    except BrokenPipeError:
        silence_stdout()
        status = READER_GONE
    raise SystemExit(status)
