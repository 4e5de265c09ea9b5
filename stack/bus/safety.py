"""The two safety latches of the node that owns the arm: a command watchdog and an emergency stop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class Watchdog:
    """Says when no command has arrived for ``timeout`` seconds; it starts expired (no command yet)."""

    def __init__(self, timeout: float, clock: Callable[[], float] = time.monotonic) -> None:
        if not timeout > 0:
            raise ValueError(f"watchdog timeout must be positive, got {timeout} s")
        self.timeout = timeout
        """Longest accepted silence between commands [s]."""
        self._clock = clock
        self._last: float | None = None

    def feed(self) -> None:
        """A command arrived now."""
        self._last = self._clock()

    def disarm(self) -> None:
        """Forget the last command (after a reset): expired until the next one."""
        self._last = None

    def age(self) -> float:
        """Time since the last command [s]; infinity before the first."""
        return float("inf") if self._last is None else self._clock() - self._last

    def remaining(self) -> float:
        """Time left before the watchdog expires [s], 0 when expired."""
        return max(0.0, self.timeout - self.age())

    @property
    def expired(self) -> bool:
        """Whether the last command is older than the timeout (or there was none)."""
        return self.age() >= self.timeout


class EstopLatch:
    """An emergency stop that stays engaged until it is released explicitly; thread-safe."""

    def __init__(self) -> None:
        self._engaged = threading.Event()
        self.reason = ""
        """Why it was engaged last."""

    def engage(self, reason: str) -> bool:
        """Engage; returns True when it was released before."""
        was_released = not self._engaged.is_set()
        self.reason = reason
        self._engaged.set()
        return was_released

    def release(self) -> bool:
        """Release; returns True when it was engaged before."""
        was_engaged = self._engaged.is_set()
        self._engaged.clear()
        return was_engaged

    @property
    def engaged(self) -> bool:
        return self._engaged.is_set()
