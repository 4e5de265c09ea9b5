"""What every ``python -m`` entry point shares: a quiet exit when the reader of its output goes away.

``python -m stack.policy.train --help | head`` (or quitting ``less`` early) closes the pipe while
the help is being written; Python then raises ``BrokenPipeError`` in the print and again in its
last flush at exit, two tracebacks for a reader that simply had enough.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import NoReturn

READER_GONE = 1
"""Exit status of a command whose output's reader went away before it finished (Python's recipe)."""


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
        sys.stdout.flush()
    except BrokenPipeError:
        silence_stdout()
        status = READER_GONE
    raise SystemExit(status)
