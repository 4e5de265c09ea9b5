"""The watchdog and the emergency stop latch."""

from __future__ import annotations

import pytest

from stack.bus.safety import EstopLatch, Watchdog


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_watchdog_expires_after_the_timeout_and_starts_expired() -> None:
    clock = Clock()
    dog = Watchdog(0.5, clock)
    assert dog.expired and dog.age() == float("inf") and dog.remaining() == 0.0
    dog.feed()
    clock.now += 0.3
    assert not dog.expired
    assert dog.remaining() == pytest.approx(0.2)
    clock.now += 0.25
    assert dog.expired
    dog.feed()
    assert not dog.expired
    dog.disarm()
    assert dog.expired


def test_watchdog_refuses_a_non_positive_timeout() -> None:
    with pytest.raises(ValueError, match="positive"):
        Watchdog(0.0)


def test_estop_latches_until_released() -> None:
    latch = EstopLatch()
    assert not latch.engaged
    assert latch.engage("button")
    assert not latch.engage("again")
    assert latch.engaged and latch.reason == "again"
    assert latch.release()
    assert not latch.release()
    assert not latch.engaged
