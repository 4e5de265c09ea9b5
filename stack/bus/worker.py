"""The shared loop of the compute nodes (IK, policy): take the newest input, compute, publish.

Zenoh callbacks only drop inputs into a :class:`~stack.bus.node.Mailbox`; one worker thread (the
caller's, in :meth:`WorkerNode.run`) does the computing, so a slow step never blocks the bus and a
backlog never builds up: when inputs come faster than the node computes, the newest one wins.
"""

from __future__ import annotations

import abc
import threading
import time
from typing import Generic, TypeVar

from stack.bus.node import Mailbox, Node

T = TypeVar("T")


class WorkerNode(abc.ABC, Generic[T]):
    """A node that turns each input of type ``T`` into an output; subclasses implement :meth:`process`."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.log = node.log
        self.inbox: Mailbox[T] = Mailbox()
        self.processed = 0
        """Inputs processed since the start."""
        self._stop = threading.Event()
        node.info = lambda: {"processed": self.processed, "overwritten": self.inbox.overwritten}

    @abc.abstractmethod
    def process(self, item: T) -> None:
        """Compute and publish the answer to one input (exceptions are logged, the node goes on)."""

    def step(self, timeout: float = 0.1) -> bool:
        """Process the newest input, waiting up to ``timeout`` [s]; False when none came."""
        item = self.inbox.get(timeout)
        if item is None:
            return False
        try:
            self.process(item)
        except Exception:  # A bad step must not stop the node; the arm's watchdog covers the gap.
            self.log.exception("processing an input failed; waiting for the next")
        self.processed += 1
        return True

    def run(self, duration: float | None = None, max_items: int | None = None) -> None:
        """Process inputs until :meth:`stop`, ``duration`` [s], or ``max_items`` inputs.

        A :meth:`stop` that comes before the run ends it at once.
        """
        deadline = time.monotonic() + duration if duration is not None else float("inf")
        start = self.processed
        try:
            while not self._stop.is_set():
                if max_items is not None and self.processed - start >= max_items:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self.step(min(remaining, 0.1))
        finally:
            self._stop.clear()  # for the next run

    def stop(self) -> None:
        """Make :meth:`run` return (from any thread)."""
        self._stop.set()
        self.inbox.wake()

    def close(self) -> None:
        self.stop()
        self.node.close()

    def serve(self, duration: float | None = None) -> None:
        """Run until killed or ``duration`` [s], then leave the bus; for entry points."""
        with self:
            try:
                self.run(duration=duration)
            except KeyboardInterrupt:
                self.log.info("interrupted; leaving the bus")

    def __enter__(self) -> WorkerNode[T]:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
