"""The base of every bus node: session, liveliness, checked publishers, subscribers and services.

A node also counts every sample that it dropped, per key and reason.

A subscriber's callback sees only samples that decoded and passed their codec's checks; any other
sample is dropped, counted per key and problem, and logged (every one of the first few per key,
then one summary line per second), and the node keeps running. Callbacks run on Zenoh's threads:
keep them short and hand work to the node's own thread through a :class:`Mailbox`.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from types import TracebackType
from typing import Any, Generic, TypeVar

import zenoh

from stack.bus.exceptions import BusError, MessageError, Problem, ServiceError
from stack.bus.keys import Keys
from stack.bus.messages import ATTACHMENT, EVENT, JSON, Codec, unpack_attachment
from stack.bus.session import BusConfig, open_session
from stack.cli import log_level, positive_seconds

T = TypeVar("T")

_pack_attachment = ATTACHMENT.pack
_time_ns = time.time_ns

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(level: str = "INFO") -> None:
    """Log to stderr with the node's name on each line; for entry points only."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT, stream=sys.stderr)


def stop_on_interrupt() -> None:
    """Let SIGINT and SIGTERM raise KeyboardInterrupt, a node's clean stop, even where SIGINT was ignored.

    The clean stop deactivates and disconnects the driver. A shell starts background jobs
    (``cmd &`` in a script) with SIGINT ignored and Python keeps that, so such a node would not
    hear the launcher's SIGINT and be killed instead; SIGTERM (``kill``, systemd, ``docker stop``)
    would end it without the clean stop. For entry points only (signal handlers belong to the main
    thread).
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default, unless its help already says it or it has none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """``--duration`` and ``--log-level``, which every node's entry point takes."""
    parser.add_argument(
        "--duration", type=positive_seconds, help="stop after this many seconds (default: run until killed)"
    )
    parser.add_argument(
        "--log-level", type=log_level, default="INFO", help="logging level (DEBUG, INFO, WARNING)"
    )


class Received(Generic[T]):
    """A sample that passed its checks.

    Made for every sample, so it is small: the sequence number and the send time are read from
    the sample's attachment only when asked for (tests and tools ask; nodes use ``value``).
    """

    __slots__ = ("_sample", "key", "received_ns", "value")

    def __init__(self, key: str, value: T, received_ns: int, sample: zenoh.Sample | None = None) -> None:
        self.key = key
        """The key it was published on."""
        self.value = value
        """The decoded value."""
        self.received_ns = received_ns
        """This node's wall clock at receipt [ns since the epoch]."""
        self._sample = sample

    def _stamp(self) -> tuple[int, int] | None:
        attachment = self._sample.attachment if self._sample is not None else None
        return unpack_attachment(attachment.to_bytes() if attachment is not None else None)

    @property
    def seq(self) -> int | None:
        """The publisher's sequence number (0, 1, 2, ...), None without our attachment."""
        stamp = self._stamp()
        return stamp[0] if stamp is not None else None

    @property
    def sent_ns(self) -> int | None:
        """The publisher's wall clock at sending [ns since the epoch], None without our attachment."""
        stamp = self._stamp()
        return stamp[1] if stamp is not None else None

    def __repr__(self) -> str:
        return (
            f"Received(key={self.key!r}, value={self.value!r}, seq={self.seq}, sent_ns={self.sent_ns}, "
            f"received_ns={self.received_ns})"
        )


class DropCounter:
    """Counts dropped samples per key and problem, and logs them without flooding the log."""

    def __init__(self, log: logging.Logger, log_first: int = 10, log_interval: float = 1.0) -> None:
        self._log = log
        self._log_first = log_first
        self._log_interval = log_interval
        self._counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
        self._unlogged: dict[str, int] = defaultdict(int)
        self._last_log: dict[str, float] = {}
        self._lock = threading.Lock()

    def drop(self, key: str, error: MessageError) -> None:
        """Count one dropped sample on ``key`` and log why."""
        with self._lock:
            counts = self._counts[key]
            counts[error.problem.value] += 1
            total = sum(counts.values())
            now = time.monotonic()
            if total > self._log_first and now - self._last_log.get(key, -1e9) < self._log_interval:
                self._unlogged[key] += 1
                return
            skipped, self._unlogged[key] = self._unlogged[key], 0
            self._last_log[key] = now
        more = f" ({skipped} more dropped since the last line)" if skipped else ""
        # A stale sample is normal traffic at an episode's edges; a malformed one is a sender's fault.
        level = logging.INFO if error.problem is Problem.STALE else logging.WARNING
        self._log.log(level, "dropped a sample on %s: %s%s", key, error, more)

    def count(self, key: str | None = None, problem: Problem | None = None) -> int:
        """Dropped samples on ``key`` (all keys when None) for ``problem`` (all when None)."""
        with self._lock:
            keys = [key] if key is not None else list(self._counts)
            return sum(
                n
                for k in keys
                for p, n in self._counts.get(k, {}).items()
                if problem is None or p == problem.value
            )

    def snapshot(self) -> dict[str, dict[str, int]]:
        """Key -> problem -> count, a copy."""
        with self._lock:
            return {key: dict(counts) for key, counts in self._counts.items()}


class TypedPublisher(Generic[T]):
    """Publishes values of one codec on one key, each with a sequence number and a send time."""

    def __init__(self, session: zenoh.Session, key: str, codec: Codec[T], *, control: bool) -> None:
        self.key = key
        self.codec = codec
        self.seq = 0
        """Sequence number of the next sample."""
        self._publisher = session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_CDR.with_schema(codec.msgtype),
            # Commands and safety go out at once, ahead of images, and are never dropped.
            congestion_control=zenoh.CongestionControl.BLOCK if control else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH if control else zenoh.Priority.DATA,
            express=control,
        )
        # Bound once: put runs for every sample sent.
        self._encode = codec.encode
        self._put = self._publisher.put

    def put(self, value: T) -> int:
        """Encode and publish ``value``; returns its sequence number.

        Raises:
            MessageError: when the value cannot be encoded (wrong shape, NaN stamp).
        """
        payload = self._encode(value)
        seq = self.seq
        self.seq = seq + 1
        self._put(payload, attachment=_pack_attachment(seq, _time_ns()))
        return seq

    def put_payload(self, payload: bytes) -> int:
        """Publish an already encoded payload (for replay and benchmarks); returns its sequence number."""
        seq = self.seq
        self.seq = seq + 1
        self._put(payload, attachment=_pack_attachment(seq, _time_ns()))
        return seq

    def undeclare(self) -> None:
        self._publisher.undeclare()


class ServiceRequest:
    """One call of a JSON service; answer it with :meth:`reply` or :meth:`fail`, now or later."""

    def __init__(self, query: zenoh.Query, request: dict[str, Any]) -> None:
        self._query = query
        self.request = request
        """The caller's JSON object ({} when it sent none)."""
        self.answered = False

    def reply(self, result: dict[str, Any]) -> None:
        """Send ``result`` to the caller."""
        self._query.reply(self._query.key_expr, JSON.encode(result))
        self._finish()

    def fail(self, message: str) -> None:
        """Send an error reply; the caller's :func:`call` raises ServiceError with ``message``."""
        self._query.reply_err(JSON.encode({"error": message}))
        self._finish()

    def _finish(self) -> None:
        self.answered = True
        self._query.drop()


def call(
    session: zenoh.Session, key: str, request: dict[str, Any] | None = None, timeout: float = 5.0
) -> dict[str, Any]:
    """Call the JSON service on ``key`` and return its reply.

    Raises:
        ServiceError: no reply within ``timeout`` [s], an error reply, or a reply that does not decode.
    """
    replies = session.get(key, payload=JSON.encode(request or {}), timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            try:
                return JSON.decode(reply.ok.payload.to_bytes())
            except MessageError as error:
                raise ServiceError(f"reply from {key} does not decode: {error}") from None
        message = reply.err.payload.to_bytes() if reply.err is not None else b""
        try:
            detail = JSON.decode(message).get("error", message)
        except MessageError:
            detail = message.decode(errors="replace")
        raise ServiceError(f"{key} refused the call: {detail}")
    raise ServiceError(
        f"no reply from {key} within {timeout} s; is the node that serves it running and connected? "
        "(python -m stack.bus.tools.monitor lists the live nodes)"
    )


class Mailbox(Generic[T]):
    """A one-item slot between a Zenoh callback and a worker thread: the newest item wins."""

    def __init__(self) -> None:
        self._item: T | None = None
        self._condition = threading.Condition()
        self.overwritten = 0
        """Items replaced before the worker took them."""

    def put(self, item: T) -> None:
        with self._condition:
            if self._item is not None:
                self.overwritten += 1
            self._item = item
            self._condition.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """The newest item, waiting up to ``timeout`` [s] (forever when None); None on timeout."""
        with self._condition:
            if self._item is None:
                self._condition.wait(timeout)
            item, self._item = self._item, None
            return item

    def wake(self) -> None:
        """Wake a waiting :meth:`get` (it returns None unless an item arrived)."""
        with self._condition:
            self._condition.notify_all()


class Node:
    """A participant of the bus with a name that tools see while it is alive.

    Example::

        with Node("ik", BusConfig(connect=("tcp/127.0.0.1:7447",))) as node:
            out = node.publisher(node.keys.cmd_joint, JOINT_COMMAND)
            node.subscribe(node.keys.joint_states, JOINT_STATE, lambda s: print(s.value))
    """

    def __init__(
        self, name: str, bus: BusConfig | None = None, *, session: zenoh.Session | None = None
    ) -> None:
        self.name = name
        self.bus = bus if bus is not None else BusConfig()
        self.keys: Keys = self.bus.keys
        self.log = logging.getLogger(f"stack.bus.{name}")
        self.drops = DropCounter(self.log)
        token = self.keys.node(name)  # a bad name is refused before a session and its port are opened
        self._owns_session = session is None
        self.session = session if session is not None else open_session(self.bus)
        self._declared: list[Any] = []
        self._closed = False
        self._token = self.session.liveliness().declare_token(token)
        self._events = self.publisher(self.keys.events, EVENT)
        self.info: Callable[[], dict[str, Any]] | None = None
        """Extra figures for the node's status reply (called on a Zenoh thread)."""
        self.serve(self.keys.node_status(name), lambda request: request.reply(self.status()))

    def publisher(self, key: str, codec: Codec[T], *, control: bool | None = None) -> TypedPublisher[T]:
        """A publisher of ``codec`` values on ``key``; ``control`` defaults to the topic's (keys.TOPICS)."""
        topic = self.keys.topic(key)
        is_control = control if control is not None else (topic.control if topic is not None else False)
        publisher = TypedPublisher(self.session, key, codec, control=is_control)
        self._declared.append(publisher)
        return publisher

    def subscribe(
        self,
        key: str,
        codec: Codec[T],
        callback: Callable[[Received[T]], None],
        *,
        on_error: Callable[[str, MessageError], None] | None = None,
    ) -> None:
        """Call ``callback`` with each valid sample on ``key``; drop, count and log the rest.

        ``on_error(key, error)`` runs after each dropped sample (the arm node holds on a bad command).
        """
        plain_key = key if not any(c in key for c in "*$") else None
        # Bound once: on_sample runs for every sample received.
        decode, drop, time_ns = codec.decode, self.drops.drop, _time_ns

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                value = decode(sample.payload.to_bytes())
            except MessageError as error:
                sample_key = plain_key or str(sample.key_expr)
                drop(sample_key, error)
                if on_error is not None:
                    on_error(sample_key, error)
                return
            try:
                callback(Received(plain_key or str(sample.key_expr), value, time_ns(), sample))
            except Exception as error:  # A bug in one handler must not stop the node.
                sample_key = plain_key or str(sample.key_expr)
                self.log.exception("handler for %s raised", sample_key)
                drop(sample_key, MessageError(Problem.HANDLER, repr(error)))

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def serve(self, key: str, handler: Callable[[ServiceRequest], None]) -> None:
        """Serve JSON calls on ``key``; ``handler`` answers each request now or later.

        A request whose payload does not decode is refused with the reason; an exception in the
        handler becomes an error reply (BusError: its message; anything else: logged as a bug).
        """

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload
            try:
                request = JSON.decode(payload.to_bytes()) if payload is not None else {}
            except MessageError as error:
                self.drops.drop(key, error)
                query.reply_err(JSON.encode({"error": f"request does not decode: {error}"}))
                query.drop()
                return
            call_ = ServiceRequest(query, request)
            try:
                handler(call_)
            except BusError as error:
                if not call_.answered:
                    call_.fail(str(error))
            except Exception as error:  # Report a handler bug to the caller and keep serving.
                self.log.exception("service %s raised", key)
                if not call_.answered:
                    call_.fail(f"internal error: {error!r}")

        self._declared.append(self.session.declare_queryable(key, on_query))

    def status(self) -> dict[str, Any]:
        """What ``srv/nodes/<name>`` replies: the name, the drop counters, and :attr:`info`'s figures."""
        return {"node": self.name, "drops": self.drops.snapshot(), **(self.info() if self.info else {})}

    def event(self, event: str, **fields: Any) -> None:
        """Publish ``{"event": event, "node": name, **fields}`` on the events key, and log it."""
        self.log.info("event %s %s", event, fields if fields else "")
        self._events.put({"event": event, "node": self.name, **fields})

    def close(self) -> None:
        """Undeclare everything; the liveliness token goes, so tools see the node leave."""
        if self._closed:
            return
        self._closed = True
        for entity in self._declared:
            entity.undeclare()
        self._token.undeclare()
        if self._owns_session:
            self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
