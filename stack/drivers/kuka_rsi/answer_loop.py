"""The answering loop: a process of its own that answers every ``<Rob>`` packet within the cycle.

The controller waits for each answer for one cycle (4 or 12 ms) and counts late ones, so the loop
must not wait for the bus, the driver or Python's global interpreter lock of the node that owns the
arm. It therefore runs in a separate process with the UDP socket, and shares two small blocks of
memory with the driver:

- the *control* block, written by the driver: the latest joint set-point and whether to follow it;
- the *state* block, written by the loop: the latest packet's positions, the correction in force
  and the counters.

Neither side ever waits for the other: the loop only *tries* the locks, and when the driver holds
one it answers from the set-point it already has and publishes its state on the next cycle.

Each answer is computed from the newest packet and the latest set-point, never from stale input:
a packet that waited more than a cycle, or that a newer packet has overtaken, is not answered (the
controller has given up on it). The correction moves toward the set-point by at most
``max_step_deg`` per answer on any axis, all axes slowed by one factor so that the move keeps its
direction, and never leads outside the joint ranges; after a cycle the controller
missed, the next answer repeats the last correction, so that the correction the controller applies
also changes by at most ``max_step_deg`` per cycle. After ``miss_limit``
consecutive cycles without an answer the loop *trips*: it stops following the set-point and holds
the correction it last sent, until the driver is activated again.

A new RSI session on the controller (its late count ``Delay D`` falls, or ``IPOC`` goes back by more
than packets are ever reordered) starts the correction again from zero at the controller's new
position, and trips the loop too: the old correction, relative to the old session's start, would
jump the arm.

A new loop can go on answering the session an earlier one answered (the driver connecting again
while the controller still runs RSI): seeded with that loop's last ``Session``, it keeps its
reference and correction, so that the arm holds where it is, unless the same checks find a new
session. A controller that still runs the old session has counted every cycle since without an
answer as late, so a late count that rose by less is a new session too. The gap itself counts as
missed cycles, as any silence does.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import multiprocessing.connection
import os
import select
import socket
import struct
import sys
import time
import types
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stack.drivers.kuka_rsi.config import RsiConfig
from stack.drivers.kuka_rsi.exceptions import RsiError, RsiProtocolError
from stack.drivers.kuka_rsi.protocol import DECIMALS, RobPacket, build_sen, ipoc_delta, parse_rob

LOG = logging.getLogger("stack.drivers.kuka_rsi")

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux socket option that stamps each datagram with its arrival time in the kernel."""
_RESOLUTION = 10.0**-DECIMALS
"""The smallest correction step the packets carry [deg]."""
_REORDER_CYCLES = 100
"""Packets arrive at most this many cycles out of order; an IPOC further back is a new session."""

COUNTERS: tuple[str, ...] = (
    "received",
    "answered",
    "malformed",
    "duplicate",
    "out_of_order",
    "stale",
    "missed",
    "slow",
    "trips",
)
"""Names of the counters, in the order of ``RsiCounters``' fields."""
(_RECEIVED, _ANSWERED, _MALFORMED, _DUPLICATE, _OUT_OF_ORDER, _STALE, _MISSED, _SLOW, _TRIPS) = range(
    len(COUNTERS)
)

STATE = np.dtype(
    [
        ("counters", np.int64, (len(COUNTERS),)),
        ("has_packet", np.int64),
        ("tripped", np.int64),
        ("following", np.int64),
        ("generation", np.int64),
        ("consecutive_missed", np.int64),
        ("controller_delay", np.int64),
        ("ipoc", np.int64),
        ("arrival_ns", np.int64),
        ("latency_count", np.int64),
        ("aipos", np.float64, (6,)),
        ("aspos", np.float64, (6,)),
        ("reference", np.float64, (6,)),
        ("correction", np.float64, (6,)),
        ("velocity", np.float64, (6,)),
        ("rist", np.float64, (6,)),
    ]
)
"""Layout of the state block the loop writes (angles [deg], velocities [deg/s], times [ns])."""

CONTROL = np.dtype(
    [("generation", np.int64), ("follow", np.int64), ("hold", np.int64), ("setpoint", np.float64, (6,))]
)
"""Layout of the control block the driver writes: ``generation`` counts activations and holds;
``hold`` set: the set-point is where the answers command the arm at the time (``AnswerLoop.hold``)."""


@dataclass(frozen=True)
class RsiCounters:
    """What happened on the link since ``connect``; every datagram lands in exactly one of the first six."""

    received: int
    """Datagrams read from the socket."""
    answered: int
    """``<Sen>`` answers sent."""
    malformed: int
    """Datagrams that are not a valid ``<Rob>`` packet; not answered, each logged."""
    duplicate: int
    """``<Rob>`` packets with the IPOC of the previous one; not answered again."""
    out_of_order: int
    """``<Rob>`` packets older than one already seen (overtaken on the way); not answered."""
    stale: int
    """``<Rob>`` packets not answered because they waited a cycle or more in the socket, or a newer
    one was already queued: the controller had given up on them."""
    missed: int
    """Controller cycles that got no answer, counted from the IPOC gaps of the answered packets."""
    slow: int
    """Answers that took more than one cycle from their packet's arrival to being sent."""
    trips: int
    """Times the loop went inactive after ``miss_limit`` consecutive missed cycles."""


@dataclass(frozen=True)
class LoopSnapshot:
    """A consistent copy of the state block (angles [deg])."""

    counters: RsiCounters
    has_packet: bool
    """Whether any valid ``<Rob>`` packet has arrived."""
    tripped: bool
    """Whether the loop holds after too many missed cycles."""
    following: bool
    """Whether the loop moves toward the set-point (active and not tripped)."""
    consecutive_missed: int
    """Missed cycles in the current run (0 while every cycle is answered)."""
    controller_delay: int
    """The controller's own count of late answers from its latest packet."""
    ipoc: int
    """IPOC of the latest packet answered."""
    arrival: float
    """Arrival time of that packet on the wall clock [s]."""
    aipos: NDArray[np.float64]
    """Actual axis positions, shape (6,) [deg]."""
    aspos: NDArray[np.float64]
    """Set-point axis positions as the controller reports them, shape (6,) [deg]."""
    reference: NDArray[np.float64]
    """``ASPos`` of the first packet: what the corrections are relative to, shape (6,) [deg]."""
    correction: NDArray[np.float64]
    """The correction AK last sent, shape (6,) [deg]."""
    velocity: NDArray[np.float64]
    """Axis velocities from consecutive ``AIPos``, shape (6,) [deg/s]."""
    rist: NDArray[np.float64] | None
    """Cartesian flange pose X Y Z [mm], A B C [deg], shape (6,); None when the controller omits it."""

    @property
    def commanded(self) -> NDArray[np.float64]:
        """The axis positions the answers command: ``reference + correction``, shape (6,) [deg]."""
        return self.reference + self.correction


@dataclass(frozen=True)
class Session:
    """What a new loop needs to go on answering the RSI session an earlier loop answered."""

    packet: RobPacket
    """The last packet the earlier loop answered; its ``delay`` is the controller's late count then."""
    reference: NDArray[np.float64]
    """What the controller's corrections are relative to, shape (6,) [deg]."""
    correction: NDArray[np.float64]
    """The correction the earlier loop last sent, which the controller holds, shape (6,) [deg]."""


def correction_range(
    reference: NDArray[np.float64], lower: NDArray[np.float64], upper: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The joint ranges in correction terms, ``(low, high)``, rounded inward onto the packets' grid.

    All arrays shape (6,) [deg]: a correction ``c`` on the grid keeps ``reference + c`` inside
    ``[lower, upper]`` exactly when ``low <= c <= high``, so that rounding cannot carry it past a limit.
    """
    low = np.ceil((lower - reference) / _RESOLUTION - 1e-6) * _RESOLUTION
    high = np.floor((upper - reference) / _RESOLUTION + 1e-6) * _RESOLUTION
    return low, high


def limit_correction(
    correction: NDArray[np.float64],
    setpoint: NDArray[np.float64],
    reference: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    max_step: float,
) -> NDArray[np.float64]:
    """The next correction: one bounded step from ``correction`` toward ``setpoint``.

    All arrays shape (6,) [deg]; ``correction`` is on the packets' grid (it is the last answer).
    The target is ``setpoint - reference`` clipped into the ranges (see ``correction_range``). The
    whole step toward it is scaled by one factor, so that no axis moves more than ``max_step``:
    scaling each axis on its own would turn the joint-space direction the IK planned, and the TCP
    would leave its straight path. Each axis's step is then rounded to the nearest point of the
    grid (``10**-DECIMALS`` deg) within ``max_step``: the direction is kept to within half a grid
    step per axis, and the range limits and the target, grid points or between two, are not passed.
    """
    low, high = correction_range(reference, lower, upper)
    want = np.minimum(np.maximum(setpoint - reference, low), high) - correction
    largest = float(np.abs(want).max())
    step = want * min(1.0, max_step / largest) if largest > 0 else np.zeros_like(want)
    # Rounding to the nearest grid point cannot pass max_step when it is a whole number of grid
    # steps (as the answerer's is); for any other, the bound keeps every axis within it.
    bound = math.floor(max_step / _RESOLUTION + 1e-6)
    units = np.clip(np.round(step / _RESOLUTION), -bound, bound)
    return np.round(correction + units * _RESOLUTION, DECIMALS)


class _Throttle:
    """Logs the first event of each kind at once, then at most one line per ``interval`` with the count."""

    def __init__(self, interval: float = 1.0) -> None:
        self.interval = interval
        self.last: dict[str, float] = {}
        self.pending: dict[str, int] = {}

    def warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        pending = self.pending.get(kind, 0) + 1
        if now - self.last.get(kind, -math.inf) >= self.interval:
            suffix = f" ({pending} since the last report)" if pending > 1 else ""
            LOG.warning("%s%s", message, suffix)
            self.last[kind] = now
            pending = 0
        self.pending[kind] = pending


class Answerer:
    """The loop's logic without sockets or processes: datagrams in, at most one answer out per batch.

    ``latency_ring``: shape (n,) [s], receives each answer's latency (packet arrival to answer sent);
    slot ``k % n`` holds the k-th. ``session``: the session an earlier loop answered, to go on with
    when the controller still runs it (see the module docstring).
    """

    def __init__(
        self,
        config: RsiConfig,
        latency_ring: NDArray[np.float64] | None = None,
        session: Session | None = None,
    ) -> None:
        self.config = config
        self.cycle_ns = int(config.cycle_time * 1e9)
        self.lower = np.rad2deg(np.asarray(config.joint_lower, dtype=float))
        self.upper = np.rad2deg(np.asarray(config.joint_upper, dtype=float))
        # A whole number of resolution steps, so that rounding the correction never exceeds it.
        self.max_step = max(1, math.floor(config.max_step_deg / _RESOLUTION + 1e-9)) * _RESOLUTION
        self.latency_ring = latency_ring if latency_ring is not None else np.zeros(config.latency_samples)
        self.counts = [0] * len(COUNTERS)
        self.latency_count = 0
        self.last_seen: int | None = None
        self.last_arrival_ns = 0
        self.latest: RobPacket | None = None
        self.reference = np.zeros(6)
        self.correction = np.zeros(6)
        self.velocity = np.zeros(6)
        self.controller_delay = 0
        self.consecutive_missed = 0
        self.tripped = False
        self.follow = False
        self.setpoint = np.zeros(6)
        self.holding = False
        """Whether ``setpoint`` is the hold point the driver asked for (see ``set_control``)."""
        self.generation = 0
        self.throttle = _Throttle()
        self.resumed: RobPacket | None = None
        """The earlier loop's last packet, until this loop answers one or finds a new session."""
        if session is not None:
            self.resumed = session.packet
            self.last_seen = session.packet.ipoc
            self.controller_delay = session.packet.delay
            self.reference = session.reference.copy()
            self.correction = session.correction.copy()

    @property
    def following(self) -> bool:
        return self.follow and not self.tripped

    def set_control(
        self, generation: int, follow: bool, setpoint: NDArray[np.float64], hold: bool = False
    ) -> None:
        """Take the driver's latest control block; a new ``generation`` with ``follow`` clears a trip.

        ``hold``: ``setpoint`` is ignored, the arm holds where the answers command it now (read
        here, between two answers, so that no step in flight is undone).
        """
        if generation != self.generation:
            self.generation = generation
            if follow and self.tripped:
                LOG.warning("reactivated after a trip; following the set-point again")
                self.tripped = False
                self.consecutive_missed = 0
        self.follow = follow
        if not hold:
            self.setpoint = setpoint
        elif not self.holding:
            self.setpoint = self.reference + self.correction
        self.holding = hold

    def _trip(self, why: str) -> None:
        if not self.tripped:
            self.tripped = True
            self.counts[_TRIPS] += 1
            LOG.error(
                "%s: %d consecutive cycles without an answer reached miss_limit=%d; holding the "
                "last correction, inactive until the driver is activated again",
                why,
                self.consecutive_missed,
                self.config.miss_limit,
            )

    def _new_session(self, why: str) -> None:
        """The controller runs RSI anew: forget the old session; its first packet starts from zero."""
        LOG.error(
            "%s: a new RSI session; the correction starts again from zero at its position, inactive "
            "until the driver is activated again",
            why,
        )
        self.latest = None
        self.resumed = None
        self.last_seen = None
        self.controller_delay = 0
        self.consecutive_missed = 0
        if not self.tripped:
            self.tripped = True
            self.counts[_TRIPS] += 1

    def _not_resumed(self, packet: RobPacket) -> str | None:
        """Why ``packet``, newer than the earlier loop's last one, is from a new session; None if it is not.

        A controller that went on with the earlier loop's session counted every cycle since without
        an answer as late. A new session counts from zero, and its ``IPOC`` need not go back (on a
        KRC it is a clock): the old correction, sent to it, would jump the arm by that correction.
        """
        previous = self.resumed
        if previous is None:
            return None
        unanswered = ipoc_delta(packet.ipoc, previous.ipoc) // self.config.ipoc_step - 1
        # One answer more may have gone out after the earlier loop last published its state.
        if packet.delay >= previous.delay + unanswered - 1:
            return None
        return (
            f"the controller's late count is {packet.delay} at IPOC {packet.ipoc}, {unanswered} cycles "
            f"without an answer after it counted {previous.delay} at IPOC {previous.ipoc}"
        )

    def handle(self, datagrams: Sequence[tuple[bytes, int, Any]], now_ns: int) -> tuple[bytes, Any] | None:
        """Account for datagrams ``(data, arrival_ns, sender)``, in arrival order, read at ``now_ns``.

        Returns the ``<Sen>`` answer to the newest fresh ``<Rob>`` packet and that packet's sender, or
        None when no packet deserves an answer. Times are on the wall clock [ns].
        """
        counts = self.counts
        newest: tuple[RobPacket, int, Any] | None = None
        for data, arrival_ns, sender in datagrams:
            counts[_RECEIVED] += 1
            try:
                packet = parse_rob(data)
            except RsiProtocolError as exc:
                counts[_MALFORMED] += 1
                self.throttle.warn("malformed", f"malformed <Rob> packet, not answered: {exc}")
                continue
            order = 1 if self.last_seen is None else ipoc_delta(packet.ipoc, self.last_seen)
            if order < -_REORDER_CYCLES * self.config.ipoc_step:
                self._new_session(f"<Rob> IPOC {packet.ipoc} is {-order} ms before {self.last_seen}")
                newest, order = None, 1
            elif order > 0 and packet.delay < self.controller_delay:
                fell = f"{self.controller_delay} to {packet.delay}"
                self._new_session(f"the controller's late count fell from {fell}")
                newest = None
            elif order > 0 and (why := self._not_resumed(packet)) is not None:
                self._new_session(why)
                newest = None
            if order == 0:
                counts[_DUPLICATE] += 1
                self.throttle.warn("duplicate", f"duplicate <Rob> IPOC {packet.ipoc}, not answered again")
                continue
            if order < 0:
                counts[_OUT_OF_ORDER] += 1
                self.throttle.warn(
                    "out_of_order", f"<Rob> IPOC {packet.ipoc} arrived after {self.last_seen}, not answered"
                )
                continue
            self.last_seen = packet.ipoc
            if newest is not None:
                counts[_STALE] += 1
            newest = (packet, arrival_ns, sender)
        if newest is None:
            # Datagrams that get no answer leave the controller as unanswered as silence does.
            self.idle(now_ns)
            return None
        packet, arrival_ns, sender = newest
        if now_ns - arrival_ns >= self.cycle_ns:
            counts[_STALE] += 1
            self.throttle.warn(
                "stale",
                f"<Rob> IPOC {packet.ipoc} waited {(now_ns - arrival_ns) / 1e6:.1f} ms in the socket, "
                "past the cycle: not answered (is the machine overloaded?)",
            )
            self.idle(now_ns)
            return None
        return self._answer(packet, arrival_ns), sender

    def _answer(self, packet: RobPacket, arrival_ns: int) -> bytes:
        # A resumed session goes on from the earlier loop's last packet: the gap counts as missed.
        previous = self.latest if self.latest is not None else self.resumed
        missed = 0
        if previous is None:
            self.reference = packet.aspos.copy()
            self.correction = np.zeros(6)
            self.setpoint = packet.aspos.copy()
        else:
            cycles = max(1, round(ipoc_delta(packet.ipoc, previous.ipoc) / self.config.ipoc_step))
            self.velocity = (packet.aipos - previous.aipos) / (cycles * self.config.cycle_time)
            missed = cycles - 1
            if missed > 0:
                self.counts[_MISSED] += missed
                self.consecutive_missed = missed
                self.throttle.warn(
                    "missed", f"{missed} cycle(s) before IPOC {packet.ipoc} got no answer from this driver"
                )
                if missed >= self.config.miss_limit:
                    self._trip(f"no <Rob> packet answered for {missed} cycles before IPOC {packet.ipoc}")
        late = packet.delay > self.controller_delay
        if late:
            self.throttle.warn(
                "delay", f"the controller counts {packet.delay} late answers at IPOC {packet.ipoc}"
            )
        self.controller_delay = packet.delay
        # The controller keeps the last correction it received, so after a cycle it missed (a gap
        # in IPOC, or a rise in its late count) it may be a step behind the last answer: this
        # answer then repeats the last correction, so that the correction the controller applies
        # never moves by more than one step per cycle.
        if self.following and not (missed or late):
            self.correction = limit_correction(
                self.correction, self.setpoint, self.reference, self.lower, self.upper, self.max_step
            )
        self.latest = packet
        self.resumed = None
        self.last_arrival_ns = arrival_ns
        self.consecutive_missed = 0
        self.counts[_ANSWERED] += 1
        return build_sen(packet.ipoc, self.correction, self.config.sen_type)

    def answering(self, arrival_ns: int, now_ns: int) -> None:
        """Record that the answer to the packet that arrived at ``arrival_ns`` is sent at ``now_ns`` [ns]."""
        latency = now_ns - arrival_ns
        if latency > self.cycle_ns:
            self.counts[_SLOW] += 1
        self.latency_ring[self.latency_count % len(self.latency_ring)] = latency * 1e-9
        self.latency_count += 1

    def idle(self, now_ns: int) -> None:
        """Account for the time since the last answered packet when none is answered now [ns]."""
        if self.latest is None:
            return
        silent = math.floor((now_ns - self.last_arrival_ns) / self.cycle_ns - 0.5)
        if silent > self.consecutive_missed:
            self.consecutive_missed = silent
            if silent >= self.config.miss_limit:
                self._trip(f"no <Rob> packet for {(now_ns - self.last_arrival_ns) / 1e6:.0f} ms")

    def publish(self, record: NDArray[Any]) -> None:
        """Write the state into ``record``, a (1,) array of dtype ``STATE``."""
        record["counters"][0] = self.counts
        record["tripped"] = self.tripped
        record["following"] = self.following
        record["generation"] = self.generation
        record["consecutive_missed"] = self.consecutive_missed
        record["latency_count"] = self.latency_count
        packet = self.latest
        if packet is None:
            return
        record["has_packet"] = 1
        record["controller_delay"] = self.controller_delay
        record["ipoc"] = packet.ipoc
        record["arrival_ns"] = self.last_arrival_ns
        record["aipos"] = packet.aipos
        record["aspos"] = packet.aspos
        record["reference"] = self.reference
        record["correction"] = self.correction
        record["velocity"] = self.velocity
        if packet.rist is not None:
            record["rist"] = packet.rist
        else:
            record["rist"] = np.nan


def _receive_all(sock: socket.socket) -> list[tuple[bytes, int, Any]]:
    """Every datagram waiting in ``sock``: ``(data, arrival_ns, sender)``, arrival from the kernel's stamp."""
    out: list[tuple[bytes, int, Any]] = []
    while True:
        try:
            data, ancillary, _, sender = sock.recvmsg(65535, socket.CMSG_SPACE(16))
        except BlockingIOError:
            return out
        arrival_ns = 0
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= 16:
                seconds, nanoseconds = struct.unpack_from("qq", payload)
                arrival_ns = seconds * 1_000_000_000 + nanoseconds
        out.append((data, arrival_ns or time.time_ns(), sender))


@dataclass(frozen=True)
class SharedBlocks:
    """The memory the driver and the loop share (see the module docstring)."""

    control: Any
    control_lock: Any
    state: Any
    state_lock: Any
    latencies: Any


def serve(
    sock: socket.socket,
    shared: SharedBlocks,
    config: RsiConfig,
    stop: multiprocessing.connection.Connection,
    log_level: int,
    session: Session | None = None,
) -> None:
    """Answer ``<Rob>`` packets on ``sock`` until ``stop`` is readable or the parent process ends.

    ``session``: the session an earlier loop answered, to go on with if the controller still runs it.
    """
    logging.basicConfig(
        level=log_level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    if config.realtime_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.realtime_priority))
        except (PermissionError, OSError) as exc:
            LOG.warning(
                "cannot take SCHED_FIFO priority %d (%s); running without it", config.realtime_priority, exc
            )
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        LOG.warning("kernel receive stamps unavailable; latencies are measured from the read instead")
    sock.setblocking(False)
    control = np.frombuffer(shared.control, dtype=CONTROL, count=1)
    state = np.frombuffer(shared.state, dtype=STATE, count=1)
    answerer = Answerer(config, np.frombuffer(shared.latencies, dtype=np.float64), session)
    waitables: list[Any] = [sock, stop]
    parent = mp.parent_process()
    if parent is not None:
        waitables.append(parent.sentinel)
    setpoint = np.zeros(6)
    while True:
        ready, _, _ = select.select(waitables, [], [], config.cycle_time)
        if len(ready) > 1 or (ready and ready[0] is not sock):
            break
        if ready:
            batch = _receive_all(sock)
            if shared.control_lock.acquire(block=False):
                generation, follow = int(control["generation"][0]), bool(control["follow"][0])
                hold = bool(control["hold"][0])
                setpoint = control["setpoint"][0].copy()
                shared.control_lock.release()
                answerer.set_control(generation, follow, setpoint, hold)
            answer = answerer.handle(batch, time.time_ns())
            if answer is not None:
                answerer.answering(answerer.last_arrival_ns, time.time_ns())
                # The answer goes back to where the packet came from, as the controller expects.
                sock.sendto(*answer)
        else:
            answerer.idle(time.time_ns())
        if shared.state_lock.acquire(block=False):
            answerer.publish(state)
            shared.state_lock.release()
    # The last state in full, for a later loop to go on from (``AnswerLoop.last_session``); a
    # parent that died holding the lock must not keep this process waiting.
    if shared.state_lock.acquire(timeout=0.1):
        answerer.publish(state)
        shared.state_lock.release()
    sock.close()


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Start a spawned process without re-running the parent's main script in it.

    ``serve`` needs nothing from that script, and a script without an ``if __name__ == "__main__"``
    guard (or a node whose main module imports the bus) would run again in the new process.
    """
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is not None:
            sys.modules["__main__"] = main


class AnswerLoop:
    """The driver's handle on the answering process.

    ``session``: the session an earlier loop answered (its ``last_session``), to go on with if the
    controller still runs it; None starts from zero at the first packet.
    """

    def __init__(self, config: RsiConfig, session: Session | None = None) -> None:
        self.config = config
        self._seed = session
        self._context = mp.get_context("spawn")
        self._shared = SharedBlocks(
            control=self._context.RawArray("b", CONTROL.itemsize),
            control_lock=self._context.Lock(),
            state=self._context.RawArray("b", STATE.itemsize),
            state_lock=self._context.Lock(),
            latencies=self._context.RawArray("d", config.latency_samples),
        )
        self._control = np.frombuffer(self._shared.control, dtype=CONTROL, count=1)
        self._state = np.frombuffer(self._shared.state, dtype=STATE, count=1)
        self._generation = 0
        self._process: Any = None
        self._stop: multiprocessing.connection.Connection | None = None
        self.address: tuple[str, int] | None = None

    def start(self) -> tuple[str, int]:
        """Bind the socket and start the answering process; returns the bound ``(host, port)``.

        Raises:
            RsiError: when the address cannot be bound.

        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.config.host, self.config.port))
        except OSError as exc:
            sock.close()
            raise RsiError(
                f"cannot listen for RSI packets on {self.config.host}:{self.config.port} ({exc}); "
                "choose a free port or stop the program that holds it"
            ) from None
        self.address = sock.getsockname()[:2]
        receive_end, self._stop = self._context.Pipe(duplex=False)
        self._process = self._context.Process(
            target=serve,
            args=(sock, self._shared, self.config, receive_end, LOG.getEffectiveLevel(), self._seed),
            name="kuka-rsi-answer",
            daemon=True,
        )
        with _main_module_hidden():
            self._process.start()
        sock.close()
        receive_end.close()
        return self.address

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def stop(self, timeout: float = 2.0) -> None:
        """End the answering process; the controller then counts late answers and stops RSI."""
        if self._process is None:
            return
        if self._stop is not None:
            # A process that has died reads no more; the pipe is then broken and there is no one to tell.
            with contextlib.suppress(BrokenPipeError):
                self._stop.send_bytes(b"stop")
            self._stop.close()
            self._stop = None
        self._process.join(timeout)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout)
        self._process = None

    def last_session(self) -> Session | None:
        """The session this loop answered, for a later loop to go on with; None before any packet.

        Meant for after ``stop``: a loop that was killed may have died holding the state lock, so the
        state is read without it then.
        """
        locked = self._shared.state_lock.acquire(timeout=0.1)
        try:
            record = self._state[0].copy()
        finally:
            if locked:
                self._shared.state_lock.release()
        if not record["has_packet"]:
            return None
        packet = RobPacket(
            ipoc=int(record["ipoc"]),
            aipos=record["aipos"].copy(),
            aspos=record["aspos"].copy(),
            delay=int(record["controller_delay"]),
        )
        return Session(packet, record["reference"].copy(), record["correction"].copy())

    def snapshot(self) -> LoopSnapshot:
        """A consistent copy of the loop's state."""
        with self._shared.state_lock:
            record = self._state[0].copy()
        rist = record["rist"].copy()
        # Until the loop has taken the latest activation, a trip it reports is from before it.
        current = int(record["generation"]) == self._generation
        return LoopSnapshot(
            counters=RsiCounters(*(int(v) for v in record["counters"])),
            has_packet=bool(record["has_packet"]),
            tripped=bool(record["tripped"]) and current,
            following=bool(record["following"]),
            consecutive_missed=int(record["consecutive_missed"]),
            controller_delay=int(record["controller_delay"]),
            ipoc=int(record["ipoc"]),
            arrival=int(record["arrival_ns"]) * 1e-9,
            aipos=record["aipos"].copy(),
            aspos=record["aspos"].copy(),
            reference=record["reference"].copy(),
            correction=record["correction"].copy(),
            velocity=record["velocity"].copy(),
            rist=None if np.isnan(rist).any() else rist,
        )

    def set_setpoint(self, setpoint_deg: NDArray[np.float64]) -> None:
        """Replace the set-point the loop moves toward, shape (6,) [deg] (ending a ``hold``)."""
        with self._shared.control_lock:
            self._control["setpoint"] = setpoint_deg
            self._control["hold"] = 0

    def hold(self) -> None:
        """Hold the arm where the answers command it when the loop next reads this, until a new set-point.

        The loop reads it between two answers, so the hold undoes no step already sent; a set-point
        the driver read and sent back could lag the answers by one.
        """
        with self._shared.control_lock:
            self._control["hold"] = 1

    def set_follow(self, follow: bool, setpoint_deg: NDArray[np.float64]) -> None:
        """Start (with a new set-point) or stop following the set-point; starting clears a trip."""
        with self._shared.control_lock:
            self._generation += 1
            self._control["setpoint"] = setpoint_deg
            self._control["follow"] = follow
            self._control["hold"] = 0
            self._control["generation"] = self._generation

    def latencies(self) -> NDArray[np.float64]:
        """The latest answer latencies, oldest first, shape (n,) [s] (packet arrival to answer sent)."""
        with self._shared.state_lock:
            count = int(self._state["latency_count"][0])
            ring = np.frombuffer(self._shared.latencies, dtype=np.float64).copy()
        size = len(ring)
        if count <= size:
            return ring[:count]
        start = count % size
        return np.concatenate([ring[start:], ring[:start]])
