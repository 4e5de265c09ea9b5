"""Bus benchmark: the project's encode -> Zenoh -> decode path against raw Zenoh bytes, same run.

Round trips between two processes on loopback (this one pings, a child ``--pong`` process
answers), three ways, each with one publisher and one subscriber per direction declared once:

- "ours", what the nodes run: ``TypedPublisher.put`` encodes the value (CDR) and publishes it
  with the sequence/time attachment; ``Node.subscribe`` in the answering process decodes and
  checks it (the drop-on-invalid path) and hands it to a callback that puts it back the same
  way; the sender's ``Node.subscribe`` decodes and checks the answer.
- "decoded": "framed" (below) with the codec's decode and checks on receipt, in both processes;
  the answer is the received bytes: "ours" less the encoding and the node's callback wrapper.
- "framed": the same Zenoh calls as "ours" (the project's publishers, QoS, encoding and
  attachment, the attachment read on receipt, which "ours" reads only when a handler asks for
  ``seq`` or ``sent_ns``) with the payload bytes as they are: what the Zenoh framing costs apart
  from the codec and the node's callback wrapper.
- "raw": bare zenoh-python as in its z_ping/z_pong, the same payload bytes and QoS, except that
  the answering side, like any receiver of the bytes, reads them (``to_bytes``) before it puts
  them back.

The modes alternate in blocks of ``--block`` round trips, in a different order every round, so
that changing machine load hits them alike; median and p99 over all blocks. The overhead is
ours' median over raw's median, minus 1; "paired" is the median over rounds of the same ratio
taken per round, between blocks run side by side, which drifts less when the machine's load
changes during the run. The overhead is split the same way, per round between neighbouring modes:
framing (framed - raw), decoding (decoded - framed: two decodes a round trip) and encoding with the
node's callback (ours - decoded: two encodes).

Also measured: one-way throughput (samples/s received and decoded in ``--seconds``), the codec
alone (a tight loop, so warm caches) against its Python implementation and rosbags' serializer
(JSON ``fastpath``: whether the C part is built), the decode where it runs in the
"decoded" round trips (between two waits on the bus, so cold caches: what the round trip pays; JSON
``<case>_decode_in_round_trip_us``), and the closed loop's achievable rate: the arm, IK and policy
nodes as three processes in lockstep (every step a full state -> image -> policy -> IK -> command
chain) and in real time at a requested rate. In real time the arm node counts its ticks while the
policy drives (from an episode's first command to its end: a reset and a grasp's close, lift and
hold, which the task drives a tick at a time, take none) and how many of them took a fresh
command: all of them, and the loop holds the rate with the policy in it. ``loop_hz`` is the
commands taken in per second of those ticks; ``loop_commands_per_s`` over all the time. The
loop's nodes default to the bus-only fakes of ``tests/bus_fakes.py``;
``--loop-arm/--loop-ik/--loop-policy`` take the real nodes' command lines.

    python bench/bus.py            # table
    python bench/bus.py --json     # one JSON object
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import shlex
import statistics
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

# Runnable as `python bench/bus.py` from a checkout, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stack.bus import messages as m
from stack.bus.exceptions import BusError
from stack.bus.keys import CAMERA_IMAGE, JOINT_STATES, TOPICS
from stack.bus.launch import NodeProcess, free_endpoint, wait_for_nodes
from stack.bus.node import Node, Received, ServiceRequest, TypedPublisher, call
from stack.bus.session import BusConfig
from stack.drivers.interface import JointState

ROOT = Path(__file__).resolve().parents[1]
NAMESPACE = "bench"
FAKES = ROOT / "tests" / "bus_fakes.py"


@dataclass(frozen=True)
class Case:
    """One message kind to send around."""

    name: str
    codec: m.Codec[Any]
    value: Any
    suffix: str
    """The real key suffix it travels on (its QoS comes from there)."""

    @property
    def control(self) -> bool:
        return TOPICS[self.suffix].control


def _image(side: int) -> m.CameraImage:
    rng = np.random.default_rng(side)
    return m.CameraImage(rng.integers(0, 256, (side, side, 3), dtype=np.uint8), 12.5)


CASES: dict[str, Case] = {
    case.name: case
    for case in (
        Case(
            "joint_state",
            m.JOINT_STATE,
            JointState(np.linspace(-1, 1, 6), np.linspace(-0.5, 0.5, 6), 0.7, 12.5),
            JOINT_STATES,
        ),
        Case("image", m.IMAGE, _image(84), CAMERA_IMAGE),
        Case("image128", m.IMAGE, _image(128), CAMERA_IMAGE),
    )
}
"""Name -> case; ``image`` is the policy's 84 x 84 RGB frame."""


def _qos(control: bool) -> dict[str, Any]:
    """The publisher options of stack.bus.node.TypedPublisher, for the raw mode too."""
    return {
        "congestion_control": zenoh.CongestionControl.BLOCK if control else zenoh.CongestionControl.DROP,
        "priority": zenoh.Priority.INTERACTIVE_HIGH if control else zenoh.Priority.DATA,
        "express": control,
    }


def _key(mode: str, direction: str, case: str) -> str:
    return f"{NAMESPACE}/{mode}/{direction}/{case}"


MODES = ("ours", "decoded", "framed", "raw")
"""Round-trip modes, see the module docstring."""
PREFIX = {mode: "" if mode == "ours" else f"{mode}_" for mode in MODES}
"""Prefix of each mode's keys in the JSON result (ours' keys have none)."""


def _framed_payload(sample: zenoh.Sample) -> bytes:
    """The payload of a sample, its attachment read as ``Node.subscribe`` reads it."""
    attachment = sample.attachment
    m.unpack_attachment(attachment.to_bytes() if attachment is not None else None)
    return sample.payload.to_bytes()


# The answering process ---------------------------------------------------------------------------


def pong(endpoint: str) -> None:
    """Answer every ping (ours: decode, check, encode, publish; framed and raw: the bytes back)."""
    node = Node("pong", BusConfig(listen=(endpoint,), namespace=NAMESPACE))
    session = node.session
    received: dict[str, int] = {}

    for case in CASES.values():
        ours: TypedPublisher[Any] = node.publisher(
            _key("ours", "pong", case.name), case.codec, control=case.control
        )
        decoded: TypedPublisher[Any] = node.publisher(
            _key("decoded", "pong", case.name), case.codec, control=case.control
        )
        framed: TypedPublisher[Any] = node.publisher(
            _key("framed", "pong", case.name), case.codec, control=case.control
        )
        raw = session.declare_publisher(_key("raw", "pong", case.name), **_qos(case.control))

        def answer_ours(sample: Received[Any], out: TypedPublisher[Any] = ours) -> None:
            out.put(sample.value)

        def answer_decoded(
            sample: zenoh.Sample,
            out: TypedPublisher[Any] = decoded,
            decode: Callable[[bytes], Any] = case.codec.decode,
        ) -> None:
            payload = _framed_payload(sample)
            decode(payload)
            out.put_payload(payload)

        def answer_framed(sample: zenoh.Sample, out: TypedPublisher[Any] = framed) -> None:
            out.put_payload(_framed_payload(sample))

        def answer_raw(sample: zenoh.Sample, out: zenoh.Publisher = raw) -> None:
            out.put(sample.payload.to_bytes())

        node.subscribe(_key("ours", "ping", case.name), case.codec, answer_ours)
        session.declare_subscriber(_key("decoded", "ping", case.name), answer_decoded)
        session.declare_subscriber(_key("framed", "ping", case.name), answer_framed)
        session.declare_subscriber(_key("raw", "ping", case.name), answer_raw)

        def count_ours(sample: Received[Any], name: str = case.name) -> None:
            received[f"ours/{name}"] = received.get(f"ours/{name}", 0) + 1

        def count_raw(sample: zenoh.Sample, name: str = case.name) -> None:
            sample.payload.to_bytes()
            received[f"raw/{name}"] = received.get(f"raw/{name}", 0) + 1

        node.subscribe(_key("ours", "stream", case.name), case.codec, count_ours)
        session.declare_subscriber(_key("raw", "stream", case.name), count_raw)
    node.serve(f"{NAMESPACE}/counts", lambda request: request.reply(dict(received)))
    stop = threading.Event()

    def quit_(request: ServiceRequest) -> None:
        request.reply({})
        stop.set()

    node.serve(f"{NAMESPACE}/quit", quit_)
    stop.wait(600)
    node.close()


# The measuring process ---------------------------------------------------------------------------


class Pinger:
    """Sends one sample and waits for its answer, in any mode, for every case."""

    def __init__(self, endpoint: str) -> None:
        self.node = Node("ping", BusConfig(connect=(endpoint,), namespace=NAMESPACE))
        self.answered = threading.Event()
        self.ours: dict[str, TypedPublisher[Any]] = {}
        self.decoded: dict[str, TypedPublisher[Any]] = {}
        self.framed: dict[str, TypedPublisher[Any]] = {}
        self.raw: dict[str, zenoh.Publisher] = {}
        self.payloads: dict[str, bytes] = {}
        self.decode_ns: dict[str, list[int]] = {}
        """Case -> the decode's own time [ns] in each "decoded" answer, timed where it runs."""
        session = self.node.session
        for case in CASES.values():
            self.ours[case.name] = self.node.publisher(
                _key("ours", "ping", case.name), case.codec, control=case.control
            )
            self.node.subscribe(_key("ours", "pong", case.name), case.codec, lambda s: self.answered.set())
            self.decoded[case.name] = self.node.publisher(
                _key("decoded", "ping", case.name), case.codec, control=case.control
            )
            self.decode_ns[case.name] = []
            session.declare_subscriber(
                _key("decoded", "pong", case.name),
                functools.partial(self._on_decoded, case.codec.decode, self.decode_ns[case.name]),
            )
            self.framed[case.name] = self.node.publisher(
                _key("framed", "ping", case.name), case.codec, control=case.control
            )
            session.declare_subscriber(_key("framed", "pong", case.name), self._on_framed)
            self.raw[case.name] = session.declare_publisher(
                _key("raw", "ping", case.name), **_qos(case.control)
            )
            session.declare_subscriber(_key("raw", "pong", case.name), self._on_raw)
            self.payloads[case.name] = case.codec.encode(case.value)

    def _on_decoded(self, decode: Callable[[bytes], Any], times: list[int], sample: zenoh.Sample) -> None:
        payload = _framed_payload(sample)
        start = time.perf_counter_ns()
        decode(payload)
        times.append(time.perf_counter_ns() - start)
        self.answered.set()

    def _on_framed(self, sample: zenoh.Sample) -> None:
        _framed_payload(sample)
        self.answered.set()

    def _on_raw(self, sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        self.answered.set()

    def round_trip(self, case: Case, mode: str, timeout: float = 1.0) -> float | None:
        """One round trip [s], or None when no answer came within ``timeout``."""
        self.answered.clear()
        start = time.perf_counter()
        if mode == "ours":
            self.ours[case.name].put(case.value)
        elif mode == "decoded":
            self.decoded[case.name].put_payload(self.payloads[case.name])
        elif mode == "framed":
            self.framed[case.name].put_payload(self.payloads[case.name])
        else:
            self.raw[case.name].put(self.payloads[case.name])
        if not self.answered.wait(timeout):
            return None
        return time.perf_counter() - start

    def wait_ready(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        for case in CASES.values():
            for mode in MODES:
                while self.round_trip(case, mode, timeout=0.2) is None:
                    if time.monotonic() > deadline:
                        raise RuntimeError("the pong process does not answer; see its output above")


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def measure_rtt(pinger: Pinger, case: Case, rounds: int, block: int) -> dict[str, list[list[float]]]:
    """Round trips [µs] per mode and round, alternating blocks, the order rotated every round."""
    times: dict[str, list[list[float]]] = {mode: [] for mode in MODES}
    lost = dict.fromkeys(MODES, 0)
    for r in range(rounds):
        order = MODES[r % len(MODES) :] + MODES[: r % len(MODES)]
        for mode in order if r % 2 == 0 else order[::-1]:
            for _ in range(max(5, block // 10)):  # warm the path after switching
                pinger.round_trip(case, mode)
            samples: list[float] = []
            for _ in range(block):
                rtt = pinger.round_trip(case, mode)
                if rtt is None:
                    lost[mode] += 1
                else:
                    samples.append(rtt * 1e6)
            times[mode].append(samples)
    if any(lost.values()):
        print(f"warning: {case.name}: lost answers {lost}", file=sys.stderr)
    return times


def paired_overhead(ours: list[list[float]], raw: list[list[float]]) -> float:
    """Median over rounds of ours' median / raw's median - 1: each ratio from blocks run side by side.

    Less sensitive than the ratio of the pooled medians to a machine whose load changes during the
    run; both are reported.
    """
    return statistics.median(a / b for a, b in _round_medians(ours, raw)) - 1


def paired_difference(more: list[list[float]], less: list[list[float]]) -> float:
    """Median over rounds of the difference of two modes' block medians [µs], as paired_overhead."""
    return statistics.median(a - b for a, b in _round_medians(more, less))


def _round_medians(first: list[list[float]], second: list[list[float]]) -> list[tuple[float, float]]:
    """Each round's block medians of two modes, over the rounds where both were answered."""
    return [
        (statistics.median(a), statistics.median(b)) for a, b in zip(first, second, strict=True) if a and b
    ]


SPLIT = (("framing", "framed", "raw"), ("decoding", "decoded", "framed"), ("encoding", "ours", "decoded"))
"""Parts of the overhead: name, the mode with it, the mode without it (see the module docstring)."""


def measure_throughput(pinger: Pinger, case: Case, seconds: float) -> dict[str, float]:
    """Samples per second received (ours: and decoded) by the other process, each mode alone."""
    session = pinger.node.session
    ours = pinger.node.publisher(_key("ours", "stream", case.name), case.codec, control=case.control)
    raw = session.declare_publisher(_key("raw", "stream", case.name), **_qos(case.control))
    time.sleep(0.3)
    rates: dict[str, float] = {}
    for mode in ("ours", "raw"):
        before = call(session, f"{NAMESPACE}/counts").get(f"{mode}/{case.name}", 0)
        payload = pinger.payloads[case.name]
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            for _ in range(50):
                if mode == "ours":
                    ours.put(case.value)
                else:
                    raw.put(payload)
        elapsed = time.perf_counter() - start
        time.sleep(0.3)  # let the tail arrive
        after = call(session, f"{NAMESPACE}/counts").get(f"{mode}/{case.name}", 0)
        rates[mode] = (after - before) / elapsed
    return rates


def measure_codecs(repeat: int = 2000) -> dict[str, float]:
    """Encode and decode alone [µs], ours (compiled, and the Python methods) and rosbags', per case."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, float] = {}

    def best(fn: Callable[[], object]) -> float:
        runs = []
        for _ in range(5):
            start = time.perf_counter()
            for _ in range(repeat):
                fn()
            runs.append((time.perf_counter() - start) / repeat * 1e6)
        return min(runs)

    for case in CASES.values():
        codec, value, msgtype = case.codec, case.value, case.codec.msgtype
        payload = codec.encode(value)
        message = store.deserialize_cdr(payload, msgtype)
        out[f"{case.name}_encode_us"] = best(functools.partial(codec.encode, value))
        out[f"{case.name}_decode_us"] = best(functools.partial(codec.decode, payload))
        # The class's methods: the Python implementation that the compiled one hands the rest to.
        out[f"python_{case.name}_encode_us"] = best(functools.partial(type(codec).encode, codec, value))
        out[f"python_{case.name}_decode_us"] = best(functools.partial(type(codec).decode, codec, payload))
        out[f"rosbags_{case.name}_encode_us"] = best(functools.partial(store.serialize_cdr, message, msgtype))
        out[f"rosbags_{case.name}_decode_us"] = best(
            functools.partial(store.deserialize_cdr, payload, msgtype)
        )
    return out


# The closed loop ---------------------------------------------------------------------------------


def measure_loop(
    arm: list[str], ik: list[str], policy: list[str], seconds: float, realtime_hz: float, log_dir: Path
) -> dict[str, Any]:
    """Loop rates of three node processes: lockstep (as fast as the chain goes) and realtime.

    ``arm``, ``ik``, ``policy``: command lines after the interpreter; the bus options are added.
    A new episode is started whenever one ends, so that control never pauses for long.
    """
    results: dict[str, Any] = {}
    for clock in ("lockstep", "realtime"):
        clock_args = [
            "--clock",
            clock,
            "--period",
            f"{1.0 / realtime_hz}",
            "--watchdog",
            "0.5",
            "--duration",
            "300",
        ]
        commands = {"arm": [*arm, *clock_args], "ik": ik, "policy": policy}
        counts, elapsed = _run_loop(commands, seconds, log_dir / f"loop-{clock}")
        results[f"{clock}_episodes"] = counts["episodes"]
        results[f"{clock}_successes"] = counts["successes"]
        if clock == "lockstep":
            results["lockstep_hz"] = counts["received"] / elapsed
        else:
            # While the policy drives (control ticks): a reset and a grasp's periods take no command.
            driven_s = max(counts["control_ticks"], 1) / realtime_hz
            results["realtime_hz"] = counts["received"] / driven_s
            results["realtime_commands_per_s"] = counts["received"] / elapsed
            results["realtime_target_hz"] = realtime_hz
            results["realtime_overruns"] = counts["overruns"]
            results["realtime_fresh_tick_ratio"] = counts["fresh_ticks"] / max(counts["control_ticks"], 1)
    return results


LOOP_COUNTS = ("received", "overruns", "control_ticks", "fresh_ticks")
"""The arm node's counters a loop run reads, before and after (see ``ArmNode.status``)."""


def _run_loop(
    commands: dict[str, list[str]], seconds: float, log_prefix: Path
) -> tuple[dict[str, int], float]:
    """The arm node's counters over one run of the three nodes (``LOOP_COUNTS``), the episodes that
    ended in it and their successes, and its seconds."""
    endpoints = [free_endpoint() for _ in commands]
    processes = []
    for index, (name, argv) in enumerate(commands.items()):
        bus = ["--listen", endpoints[index], *(a for e in endpoints[:index] for a in ("--connect", e))]
        processes.append(NodeProcess(name, [*argv, *bus], Path(f"{log_prefix}-{name}.log")).start())
    watcher = Node("bench-loop", BusConfig(connect=(endpoints[0],)))
    ended, stop, measuring = threading.Event(), threading.Event(), threading.Event()
    outcomes = {"episodes": 0, "successes": 0}

    def on_event(sample: Received[dict[str, Any]]) -> None:
        if sample.value.get("event") == "episode_end":
            if measuring.is_set():
                outcomes["episodes"] += 1
                outcomes["successes"] += bool(sample.value.get("success"))
            ended.set()

    def episodes() -> None:
        seed = 0
        while not stop.is_set():
            ended.clear()
            call(watcher.session, watcher.keys.srv_reset, {"seed": seed}, timeout=30.0)
            seed += 1
            while not (ended.wait(0.1) or stop.is_set()):
                pass

    watcher.subscribe(watcher.keys.events, m.EVENT, on_event)
    resetter = threading.Thread(target=episodes)
    try:
        deadline = time.monotonic() + 120
        while True:
            dead = [p.name for p in processes if not p.running()]
            if dead:
                raise RuntimeError(f"loop nodes {dead} exited; see {log_prefix}-*.log")
            try:
                wait_for_nodes(watcher.session, watcher.keys, list(commands), timeout=1.0)
                break
            except BusError:
                if time.monotonic() > deadline:
                    raise
        _arm_status(watcher)
        resetter.start()
        time.sleep(1.0)  # the first episode under way
        before, start = _arm_status(watcher), time.monotonic()
        measuring.set()
        time.sleep(seconds)
        after = _arm_status(watcher)
        measuring.clear()
        # Fresh commands: each one went state -> image -> policy -> IK -> arm.
        counts = {key: after[key] - before[key] for key in LOOP_COUNTS}
        return counts | outcomes, time.monotonic() - start
    finally:
        stop.set()
        if resetter.is_alive():
            resetter.join(30)
        watcher.close()
        for process in processes:
            process.stop()


def _arm_status(watcher: Node) -> dict[str, Any]:
    for _ in range(50):
        try:
            return call(watcher.session, watcher.keys.srv_status, timeout=1.0)
        except Exception:  # the arm may still be starting
            time.sleep(0.1)
    raise RuntimeError("the arm node does not answer its status service")


# Main -------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--rounds", type=int, default=20, help="alternating blocks per mode and case")
    parser.add_argument("--block", type=int, default=100, help="round trips per block")
    parser.add_argument("--seconds", type=float, default=1.5, help="duration of each throughput run [s]")
    parser.add_argument("--loop-seconds", type=float, default=5.0, help="duration of each loop run [s]")
    parser.add_argument("--loop-hz", type=float, default=50.0, help="requested rate of the realtime loop")
    parser.add_argument("--no-loop", action="store_true", help="skip the closed-loop runs")
    parser.add_argument(
        "--loop-arm", default=f"{FAKES} arm --no-task", help="arm node command (after python)"
    )
    parser.add_argument("--loop-ik", default=f"{FAKES} ik --duration 300", help="IK node command")
    parser.add_argument("--loop-policy", default=f"{FAKES} policy --duration 300", help="policy node command")
    parser.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        pong(args.pong)
        return

    endpoint = free_endpoint()
    log_dir = ROOT / "runs" / "bench_bus"
    log_dir.mkdir(parents=True, exist_ok=True)
    child = NodeProcess(
        "pong", [str(Path(__file__).resolve()), "--pong", endpoint], log_dir / "pong.log"
    ).start()
    pinger = Pinger(endpoint)
    result: dict[str, Any] = {
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "fastpath": m.FASTPATH,
    }
    try:
        pinger.wait_ready()
        for case in CASES.values():
            rounds = measure_rtt(pinger, case, args.rounds, args.block)
            size = len(pinger.payloads[case.name])
            for mode, prefix in PREFIX.items():
                times = [rtt for block in rounds[mode] for rtt in block]
                result[f"{prefix}{case.name}_rtt_median_us"] = statistics.median(times)
                result[f"{prefix}{case.name}_rtt_p99_us"] = percentile(times, 99)
            result[f"{case.name}_bytes"] = size
            result[f"{case.name}_overhead"] = (
                result[f"{case.name}_rtt_median_us"] / result[f"raw_{case.name}_rtt_median_us"] - 1
            )
            result[f"{case.name}_overhead_paired"] = paired_overhead(rounds["ours"], rounds["raw"])
            for part, more, less in SPLIT:
                result[f"{case.name}_{part}_us"] = paired_difference(rounds[more], rounds[less])
            decodes = pinger.decode_ns[case.name]
            result[f"{case.name}_decode_in_round_trip_us"] = statistics.median(decodes) / 1e3
        for case in CASES.values():
            rates = measure_throughput(pinger, case, args.seconds)
            result[f"{case.name}_throughput_hz"] = rates["ours"]
            result[f"raw_{case.name}_throughput_hz"] = rates["raw"]
        try:
            call(pinger.node.session, f"{NAMESPACE}/quit", timeout=2.0)
        except Exception:  # the child is stopped below either way
            pass
    finally:
        pinger.node.close()
        child.stop()
    result |= measure_codecs()
    if not args.no_loop:
        loop = measure_loop(
            shlex.split(args.loop_arm),
            shlex.split(args.loop_ik),
            shlex.split(args.loop_policy),
            args.loop_seconds,
            args.loop_hz,
            log_dir,
        )
        result["loop_lockstep_hz"] = loop["lockstep_hz"]
        result["loop_hz"] = loop["realtime_hz"]
        result["loop_commands_per_s"] = loop["realtime_commands_per_s"]
        result["loop_target_hz"] = loop["realtime_target_hz"]
        result["loop_overruns"] = loop["realtime_overruns"]
        result["loop_fresh_tick_ratio"] = loop["realtime_fresh_tick_ratio"]
        for clock in ("lockstep", "realtime"):
            result[f"loop_{clock}_episodes"] = loop[f"{clock}_episodes"]
            result[f"loop_{clock}_successes"] = loop[f"{clock}_successes"]
        result["loop_control_hz"] = loop["realtime_fresh_tick_ratio"] * args.loop_hz
        result["loop_nodes"] = {"arm": args.loop_arm, "ik": args.loop_ik, "policy": args.loop_policy}
    if args.json:
        print(json.dumps(result))
        return
    columns = (*(f"{mode} med" for mode in MODES), "ours p99", "raw p99", "overhead", "paired")
    print(f"{'round trip [µs]':<22} " + " ".join(f"{c:>11}" for c in columns) + f" {'bytes':>7}")
    for name in CASES:
        figures = [result[f"{prefix}{name}_rtt_median_us"] for prefix in PREFIX.values()]
        figures += [result[f"{name}_rtt_p99_us"], result[f"raw_{name}_rtt_p99_us"]]
        print(
            f"{name:<22} "
            + " ".join(f"{x:>11.1f}" for x in figures)
            + f" {result[f'{name}_overhead']:>+11.1%} {result[f'{name}_overhead_paired']:>+11.1%}"
            + f" {result[f'{name}_bytes']:>7}"
        )
    print(f"\n{'overhead, paired [µs]':<22} " + " ".join(f"{part:>10}" for part, _, _ in SPLIT))
    for name in CASES:
        print(f"{name:<22} " + " ".join(f"{result[f'{name}_{part}_us']:>+10.1f}" for part, _, _ in SPLIT))
    print(f"\n{'throughput [1/s]':<22} {'ours':>9} {'raw':>9}")
    for name in CASES:
        print(
            f"{name:<22} {result[f'{name}_throughput_hz']:>9.0f} {result[f'raw_{name}_throughput_hz']:>9.0f}"
        )
    print(
        f"\n{'codec [µs]':<22} {'encode':>9} {'decode':>9} {'python enc':>11} {'python dec':>11}"
        f" {'rosbags enc':>12} {'rosbags dec':>12} {'decode in a round trip':>23}"
        + ("" if result["fastpath"] else "  (C part not built: encode/decode are Python's)")
    )
    for name in CASES:
        print(
            f"{name:<22} {result[f'{name}_encode_us']:>9.2f} {result[f'{name}_decode_us']:>9.2f} "
            f"{result[f'python_{name}_encode_us']:>11.2f} {result[f'python_{name}_decode_us']:>11.2f} "
            f"{result[f'rosbags_{name}_encode_us']:>12.2f} {result[f'rosbags_{name}_decode_us']:>12.2f}"
            f" {result[f'{name}_decode_in_round_trip_us']:>23.2f}"
        )
    if "loop_hz" in result:
        print(
            f"\nclosed loop: lockstep {result['loop_lockstep_hz']:.0f} steps/s; realtime, while the "
            f"policy drives, {result['loop_hz']:.1f} commands/s of {result['loop_target_hz']:.0f} Hz "
            f"requested, {result['loop_fresh_tick_ratio']:.1%} of the ticks with a fresh command "
            f"({result['loop_control_hz']:.1f} Hz; {result['loop_commands_per_s']:.1f} commands/s over "
            f"all the time, resets and grasps included; {result['loop_overruns']} overruns); "
            f"episodes ended (successes): lockstep "
            f"{result['loop_lockstep_episodes']} ({result['loop_lockstep_successes']}), realtime "
            f"{result['loop_realtime_episodes']} ({result['loop_realtime_successes']}); "
            f"nodes: {result['loop_nodes']}"
        )


if __name__ == "__main__":
    main()
