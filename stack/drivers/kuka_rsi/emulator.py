"""An RSI controller emulator for tests: ``python -m stack.drivers.kuka_rsi.emulator --help``.

It plays the KUKA controller's side of Ethernet RSI over UDP: every cycle it sends a ``<Rob>``
packet to the driver, waits one cycle for the ``<Sen>`` answer with the same IPOC (late: it
arrived, by the kernel's receive stamp, more than a cycle after the packet left),
applies its axis corrections ``AK`` (absolute mode: relative to the set-point when RSI started;
a missing answer keeps the previous correction, as ``HOLDON`` does), and counts late answers in
``<Delay D>``. After more than ``max_late`` late answers it stops, as the controller ends RSI.
The actual axis positions follow the set-point one cycle later.

Faults, drawn per cycle from ``seed``: a packet is dropped, delayed, duplicated or corrupted
(truncated, a number replaced by text or NaN, the IPOC removed, or random bytes); an answer is
discarded on arrival; and an outage stops all packets for a run of cycles.

On exit it prints a summary (``--json``: one JSON object) and, with ``--record PATH.npz``, saves
per-cycle arrays. Exit status: 0 after all cycles, 2 when stopped for too many late answers, 3
when the driver never answered.
"""

from __future__ import annotations

import heapq
import json
import math
import select
import socket
import struct
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stack import cli
from stack.drivers.kuka_rsi.config import parse_address
from stack.drivers.kuka_rsi.exceptions import RsiError, RsiProtocolError
from stack.drivers.kuka_rsi.protocol import build_rob, parse_sen
from stack.robot.dh import dh_forward_kinematics

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)

FAULTS: tuple[str, ...] = ("none", "drop", "delay", "duplicate", "corrupt", "outage")
"""Codes of the per-cycle ``fault`` record, by index."""
CORRUPTIONS: tuple[str, ...] = ("truncate", "text", "nan", "no_ipoc", "garbage")
"""Ways a packet is corrupted; each leaves a packet that a correct parser rejects."""


@dataclass(frozen=True)
class EmulatorConfig:
    """The emulated controller: where it sends, its cycle, its arm, and the faults it injects."""

    driver: str = "127.0.0.1:59152"
    """HOST:PORT of the driver, where ``<Rob>`` packets go."""
    bind: str = "127.0.0.1:0"
    """HOST:PORT the emulator sends from and receives answers on (port 0: any free one)."""
    cycle_time: float = 0.004
    """RSI cycle [s]: 0.004 (IPO_FAST) or 0.012 (IPO)."""
    cycles: int = 2500
    """Cycles to run, counted from the first answer."""
    start_deg: tuple[float, ...] = (0.0, -30.0, 100.0, 0.0, 20.0, 0.0)
    """Axis positions A1..A6 when RSI starts [deg]."""
    max_late: int = 100
    """Late answers tolerated after the first; one more stops RSI, as the controller's timeout does."""
    wait_for_driver: float = 10.0
    """How long to wait for the first answer [s]; ``max_late`` counts only the late answers after it."""
    ipoc_start: int = 100000
    """IPOC of the first packet; it grows by the cycle in milliseconds."""
    seed: int = 0
    """Seed of every random fault."""
    drop: float = 0.0
    """Fraction of ``<Rob>`` packets not sent."""
    delay: float = 0.0
    """Fraction of ``<Rob>`` packets sent ``delay_cycles`` late."""
    delay_cycles: float = 1.5
    """How late a delayed packet is sent [cycles]."""
    duplicate: float = 0.0
    """Fraction of ``<Rob>`` packets sent twice."""
    corrupt: float = 0.0
    """Fraction of ``<Rob>`` packets corrupted so that they cannot be parsed."""
    drop_reply: float = 0.0
    """Fraction of ``<Sen>`` answers discarded on arrival (the answer lost on the way back)."""
    outage_start: int = -1
    """First cycle of an outage in which no packet is sent; -1: no outage."""
    outage_cycles: int = 0
    """Length of the outage [cycles]."""
    record: str = ""
    """Save per-cycle arrays to this ``.npz`` file; empty: do not."""
    json: bool = False
    """Print the summary as one JSON object."""

    def __post_init__(self) -> None:
        rates = (self.drop, self.delay, self.duplicate, self.corrupt, self.drop_reply)
        # NaN passes every comparison, so each number is checked to be finite too.
        if not all(math.isfinite(r) and r >= 0 for r in rates) or sum(rates[:4]) > 1 or rates[4] > 1:
            raise RsiError("fault rates must be in [0, 1], and drop+delay+duplicate+corrupt at most 1")
        if len(self.start_deg) != 6 or not all(math.isfinite(v) for v in self.start_deg):
            raise RsiError("start_deg needs six finite axis positions A1..A6 [deg]")
        if not (0 < self.cycle_time < math.inf) or self.cycles < 1:
            raise RsiError("cycle_time must be positive and finite, and cycles at least 1")
        if not (0 <= self.delay_cycles < math.inf) or self.outage_cycles < 0 or self.ipoc_start < 0:
            raise RsiError("delay_cycles must be finite and >= 0, outage_cycles and ipoc_start >= 0")
        if not (0 <= self.wait_for_driver < math.inf):
            raise RsiError("wait_for_driver must be finite and >= 0 [s]")


@dataclass
class Summary:
    """What the emulated controller saw."""

    cycles: int = 0
    """Cycles run after the first answer."""
    stopped: str = ""
    """Why RSI stopped before ``cycles``; empty when it ran them all."""
    sent: int = 0
    """``<Rob>`` datagrams sent, duplicates and corrupted ones included."""
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    corrupted: int = 0
    outage: int = 0
    """Cycles without a packet because of the outage."""
    on_time: int = 0
    """Cycles whose answer arrived before the next cycle and was applied."""
    late: int = 0
    """Cycles after the first answer without an applied answer."""
    startup_late: int = 0
    """Cycles before the first answer; ``<Delay D>`` counts them too, as the controller does."""
    late_answers: int = 0
    """Answers that matched an earlier cycle's IPOC (arrived after their cycle ended)."""
    bad_answers: int = 0
    """Datagrams that were not a valid ``<Sen>``, or whose IPOC was never sent."""
    dropped_answers: int = 0
    duplicate_answers: int = 0
    rtt_median_us: float = math.nan
    """Median time from sending a packet to its answer's arrival, over every matched answer [us]."""
    rtt_p99_us: float = math.nan
    rtt_max_us: float = math.nan
    late_fraction: float = 0.0
    """``late / cycles``."""
    max_step_deg: float = 0.0
    """Largest change of the correction in force from one cycle to the next, over all axes [deg]."""
    overruns: int = 0
    """Cycles the emulator itself started more than half a cycle late (its machine was busy)."""
    final_aipos_deg: list[float] = field(default_factory=list)
    """Actual axis positions at the end [deg]."""


def kuka_pose(q_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """Flange pose X Y Z [mm], A B C [deg] (R = Rz(A) Ry(B) Rx(C)) for axis positions ``q_deg`` (6,)."""
    transform = dh_forward_kinematics(np.deg2rad(q_deg))
    r = transform[:3, :3]
    a = math.atan2(r[1, 0], r[0, 0])
    b = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    c = math.atan2(r[2, 1], r[2, 2])
    return np.concatenate([transform[:3, 3] * 1000.0, np.rad2deg([a, b, c])])


def corrupt_packet(data: bytes, mode: int, position: float, noise: bytes) -> bytes:
    """``data`` damaged as ``CORRUPTIONS[mode]``; ``position`` in [0, 1) picks where; ``noise``: bytes."""
    kind = CORRUPTIONS[mode]
    if kind == "truncate":
        return data[: 1 + int(position * (len(data) - 2))]
    if kind == "text":
        return data.replace(b'<AIPos A1="', b'<AIPos A1="#', 1)
    if kind == "nan":
        start = data.index(b'A3="', data.index(b"<ASPos")) + 4
        return data[:start] + b"nan" + data[data.index(b'"', start) :]
    if kind == "no_ipoc":
        return data[: data.index(b"<IPOC>")] + b"</Rob>"
    return noise[: len(data)]


class Emulator:
    """The controller side of RSI; ``run`` returns the summary and the per-cycle records."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self.driver = parse_address(config.driver)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(parse_address(config.bind))
        self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self.sock.setblocking(False)
        self.step = max(1, round(config.cycle_time * 1000))
        self.cycle_ns = int(config.cycle_time * 1e9)

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.driver)
        except OSError:
            pass  # the driver is not listening (yet): the packet is lost, as on a real network

    def run(self) -> tuple[Summary, dict[str, NDArray[Any]]]:
        cfg = self.config
        n = cfg.cycles
        summary = Summary()
        rec = {
            "ipoc": np.zeros(n, np.int64),
            "fault": np.zeros(n, np.int64),
            "on_time": np.zeros(n, bool),
            "rtt": np.full(n, np.nan),
            "correction": np.zeros((n, 6)),
            "aspos": np.zeros((n, 6)),
            "aipos": np.zeros((n, 6)),
        }
        answers: list[tuple[int, NDArray[np.float64]]] = []
        rtts: list[float] = []
        rng = np.random.default_rng(cfg.seed)
        start = np.asarray(cfg.start_deg, dtype=float)
        correction = np.zeros(6)
        aipos = start.copy()
        ipoc = cfg.ipoc_start
        sent_at: dict[int, int] = {}
        answered: set[int] = set()
        delayed: list[tuple[float, int, bytes]] = []
        started = False
        wait_until = time.perf_counter() + cfg.wait_for_driver
        next_cycle = time.perf_counter()
        k = 0
        while k < n:
            aspos = start + correction
            packet = build_rob(
                ipoc, aipos, aspos, delay=summary.startup_late + summary.late, rist=kuka_pose(aipos)
            )
            fault, lose = 0, 1.0
            if started:
                u, mode, position, lose = rng.random(4)
                if cfg.outage_start <= k < cfg.outage_start + cfg.outage_cycles:
                    fault = 5
                elif u < cfg.drop:
                    fault = 1
                elif u < cfg.drop + cfg.delay:
                    fault = 2
                elif u < cfg.drop + cfg.delay + cfg.duplicate:
                    fault = 3
                elif u < cfg.drop + cfg.delay + cfg.duplicate + cfg.corrupt:
                    fault = 4
                    noise = np.random.default_rng([cfg.seed, k]).bytes(len(packet))
                    packet = corrupt_packet(packet, int(mode * len(CORRUPTIONS)), float(position), noise)
            send_ns, send_perf = time.time_ns(), time.perf_counter()
            if send_perf > next_cycle + cfg.cycle_time / 2:
                summary.overruns += 1
            # Each answer gets a whole cycle from the moment its packet leaves, as from a real-time
            # controller; this process's own delays stretch the cycle instead of shortening it.
            next_cycle = send_perf + cfg.cycle_time
            sent_at[ipoc] = send_ns
            if fault in (0, 3, 4):
                self._send(packet)
                summary.sent += 1
                if fault == 3:
                    self._send(packet)
                    summary.sent += 1
            elif fault == 2:
                due = time.perf_counter() + cfg.delay_cycles * cfg.cycle_time
                heapq.heappush(delayed, (due, ipoc, packet))
            deadline_ns = send_ns + self.cycle_ns
            got: NDArray[np.float64] | None = None
            while True:
                now = time.perf_counter()
                while delayed and delayed[0][0] <= now:
                    self._send(heapq.heappop(delayed)[2])
                    summary.sent += 1
                wait = next_cycle - now
                if delayed:
                    wait = min(wait, delayed[0][0] - now)
                over = now >= next_cycle
                # Past the cycle, still read what is waiting: the kernel's arrival stamps tell
                # whether an answer came in time although this process was too busy to read it.
                readable, _, _ = select.select([self.sock], [], [], 0.0 if over else max(wait, 0.0))
                if over and not readable:
                    break
                if not readable:
                    continue
                for data, arrival_ns in self._receive_all():
                    try:
                        answer = parse_sen(data)
                    except RsiProtocolError:
                        summary.bad_answers += 1
                        continue
                    if answer.ipoc not in sent_at:
                        summary.bad_answers += 1
                        continue
                    if answer.ipoc in answered:
                        summary.duplicate_answers += 1
                        continue
                    answered.add(answer.ipoc)
                    answers.append((answer.ipoc, answer.corrections))
                    rtts.append((arrival_ns - sent_at[answer.ipoc]) * 1e-3)
                    if answer.ipoc != ipoc or arrival_ns > deadline_ns:
                        summary.late_answers += 1
                        continue
                    if started and lose < cfg.drop_reply:
                        summary.dropped_answers += 1
                        continue
                    rec["rtt"][k] = rtts[-1]
                    got = answer.corrections
            if got is not None:
                correction = got
                started = True
            if not started:
                summary.startup_late += 1
                if time.perf_counter() > wait_until:
                    summary.stopped = f"no answer from {cfg.driver} within {cfg.wait_for_driver} s"
                    break
                ipoc += self.step
                aipos = aspos
                continue
            rec["ipoc"][k], rec["fault"][k], rec["on_time"][k] = ipoc, fault, got is not None
            rec["correction"][k], rec["aspos"][k], rec["aipos"][k] = correction, aspos, aipos
            if got is None:
                summary.late += 1
            summary.dropped += fault == 1
            summary.delayed += fault == 2
            summary.duplicated += fault == 3
            summary.corrupted += fault == 4
            summary.outage += fault == 5
            summary.on_time += got is not None
            k += 1
            summary.cycles = k
            for old in [i for i in sent_at if i < ipoc - 64 * self.step]:
                del sent_at[old]
            ipoc += self.step
            aipos = aspos
            if summary.late > cfg.max_late:
                summary.stopped = f"more than {cfg.max_late} late answers since the first answer"
                break
        records = {key: value[: summary.cycles] for key, value in rec.items()}
        records["answer_ipoc"] = np.array([i for i, _ in answers], np.int64)
        records["answer_correction"] = np.array([c for _, c in answers]).reshape(-1, 6)
        self._summarise(summary, records, rtts, aipos)
        return summary, records

    def _summarise(
        self,
        summary: Summary,
        records: dict[str, NDArray[Any]],
        rtts: list[float],
        aipos: NDArray[np.float64],
    ) -> None:
        if rtts:
            values = np.asarray(rtts)
            summary.rtt_median_us = float(np.median(values))
            summary.rtt_p99_us = float(np.percentile(values, 99))
            summary.rtt_max_us = float(values.max())
        if summary.cycles:
            summary.late_fraction = summary.late / summary.cycles
            steps = np.abs(np.diff(records["correction"], axis=0, prepend=np.zeros((1, 6))))
            summary.max_step_deg = float(steps.max())
        summary.final_aipos_deg = [float(v) for v in aipos]

    def _receive_all(self) -> list[tuple[bytes, int]]:
        out: list[tuple[bytes, int]] = []
        while True:
            try:
                data, ancillary, _, _ = self.sock.recvmsg(65535, socket.CMSG_SPACE(16))
            except BlockingIOError:
                return out
            arrival_ns = 0
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= 16:
                    seconds, nanoseconds = struct.unpack_from("qq", payload)
                    arrival_ns = seconds * 1_000_000_000 + nanoseconds
            out.append((data, arrival_ns or time.time_ns()))

    def close(self) -> None:
        self.sock.close()


def main(argv: list[str] | None = None) -> int:
    import tyro

    config = tyro.cli(EmulatorConfig, args=argv, description=__doc__)
    emulator = Emulator(config)
    try:
        summary, records = emulator.run()
    finally:
        emulator.close()
    if config.record:
        with open(config.record, "wb") as file:
            np.savez(file, allow_pickle=False, **records)
    report = asdict(summary)
    if config.json:
        print(json.dumps(report), flush=True)
    else:
        print(" ".join(f"{key}={value}" for key, value in report.items()), flush=True)
    if summary.stopped and summary.cycles == 0:
        return 3
    return 2 if summary.stopped else 0


if __name__ == "__main__":
    cli.run(main)
