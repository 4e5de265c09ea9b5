"""Shared pieces of the bus tests: free loopback endpoints, bounded waits, warm-up of links."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from stack.bus.launch import free_endpoint
from stack.bus.node import Node
from stack.bus.session import BusConfig


def wait_until(condition: Callable[[], object], timeout: float = 10.0, poll: float = 0.01) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` [s] passes; returns whether it held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(poll)
    return bool(condition())


def hub_and_peer(namespace: str = "stack/arm0") -> tuple[BusConfig, BusConfig]:
    """A listening config on a free loopback port and one that connects to it."""
    endpoint = free_endpoint()
    return BusConfig(listen=(endpoint,), namespace=namespace), BusConfig(
        connect=(endpoint,), namespace=namespace
    )


def wait_for_subscriber(session: zenoh.Session, key: str, timeout: float = 10.0) -> bool:
    """Whether a subscriber on ``key`` became reachable from ``session`` within ``timeout`` [s]."""
    publisher = session.declare_publisher(key)
    try:
        # zenoh-python returns a MatchingStatus here (its stub says bool).
        return wait_until(lambda: getattr(publisher.matching_status, "matching", False), timeout)
    finally:
        publisher.undeclare()


@contextmanager
def running(node: Any, client: Node, duration: float = 60.0) -> Iterator[None]:
    """Run ``node`` (a worker with ``run(duration)``, ``stop()``, ``close()``) in a thread for the block;
    then stop and close it, and close ``client``."""
    thread = threading.Thread(target=node.run, kwargs={"duration": duration})
    thread.start()
    try:
        yield
    finally:
        node.stop()
        thread.join(10)
        node.close()
        client.close()


def assert_a_stop_before_the_run_ends_it(node: Any) -> None:
    """``node.stop()`` before ``node.run()`` ends that run at once; a later run serves its whole duration."""
    node.stop()  # e.g. from a signal handler while the driver connects
    started = time.monotonic()
    node.run(duration=30.0)
    assert time.monotonic() - started < 15.0
    started = time.monotonic()
    node.run(duration=0.3)
    assert time.monotonic() - started >= 0.3
