"""Reply latency of the RSI answering loop against the controller emulator, at 4 ms and 12 ms cycles.

For each cycle time, in one run, side by side:

- ``driver``: ``RsiDriver`` (its answering process parses each ``<Rob>``, limits the correction
  and answers) while a thread of this process updates the set-point at 50 Hz, as the bus does;
- ``driver_fifo``: the same with the answering process at SCHED_FIFO priority
  ``--realtime-priority`` (``RsiConfig.realtime_priority``), where this machine allows it;
- ``raw_echo``: the floor, a bare Python process that answers each packet with a fixed ``<Sen>``
  carrying the packet's IPOC, without parsing.

Reported per mode: the emulator's round trip (its send to the answer's arrival, kernel stamps)
median / p99 / worst, and the fraction of cycles whose answer was late; for the driver also its
own reply latency (packet arrival to answer sent) median / p99 / worst. ``--json`` prints one
JSON object. The goal: no late answer at 12 ms, under 1 % late at 4 ms.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stack.drivers.interface import JointCommand  # noqa: E402
from stack.drivers.kuka_rsi.config import RsiConfig  # noqa: E402
from stack.drivers.kuka_rsi.driver import RsiDriver  # noqa: E402

START = (0.0, -30.0, 100.0, 0.0, 20.0, 0.0)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def serve_echo(port: int) -> None:
    """The raw peer: answer every datagram with a fixed ``<Sen>`` that echoes its IPOC."""
    ipoc = re.compile(rb"<IPOC>(\d+)</IPOC>")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    head = b'<Sen Type="ImFree"><AK A1="0.0" A2="0.0" A3="0.0" A4="0.0" A5="0.0" A6="0.0"/><IPOC>'
    while True:
        data, sender = sock.recvfrom(65535)
        match = ipoc.search(data)
        if match:
            sock.sendto(head + match.group(1) + b"</IPOC></Sen>", sender)


def emulator(port: int, cycle_time: float, cycles: int) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "stack.drivers.kuka_rsi.emulator", "--driver", f"127.0.0.1:{port}"]
    args += ["--cycle-time", str(cycle_time), "--cycles", str(cycles), "--max-late", str(cycles), "--json"]
    args += ["--start-deg", *(str(v) for v in START)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)


def finish(process: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    out, _ = process.communicate(timeout=timeout)
    summary: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return {
        "cycles": summary["cycles"],
        "late": summary["late"],
        "late_fraction": summary["late_fraction"],
        "rtt_median_us": summary["rtt_median_us"],
        "rtt_p99_us": summary["rtt_p99_us"],
        "rtt_max_us": summary["rtt_max_us"],
        "max_step_deg": summary["max_step_deg"],
    }


def run_raw_echo(cycle_time: float, cycles: int) -> dict[str, Any]:
    port = free_udp_port()
    echo = subprocess.Popen([sys.executable, __file__, "--serve-echo", str(port)], cwd=ROOT)
    try:
        return finish(emulator(port, cycle_time, cycles), timeout=cycles * cycle_time * 3 + 60)
    finally:
        echo.kill()
        echo.wait()


def run_driver(cycle_time: float, cycles: int, realtime_priority: int) -> dict[str, Any]:
    port = free_udp_port()
    process = emulator(port, cycle_time, cycles)
    config = RsiConfig(
        host="127.0.0.1",
        port=port,
        cycle_time=cycle_time,
        max_step_deg=0.05,
        miss_limit=max(cycles, 1),
        connect_timeout=30.0,
        realtime_priority=realtime_priority,
    )
    driver = RsiDriver(config=config)
    stop = threading.Event()

    def bus() -> None:
        # The set-point moves as the IK's commands would: a slow sweep on every axis, at 50 Hz.
        t0 = time.monotonic()
        while not stop.wait(0.02):
            phase = 2 * math.pi * 0.2 * (time.monotonic() - t0)
            driver.send(JointCommand(np.deg2rad(np.asarray(START) + 10.0 * math.sin(phase))))

    with driver:
        driver.activate()
        thread = threading.Thread(target=bus, daemon=True)
        thread.start()
        try:
            result = finish(process, timeout=cycles * cycle_time * 3 + 60)
        finally:
            stop.set()
            thread.join()
        latencies = driver.latencies() * 1e6
        report = driver.diagnostics()
    result.update(
        reply_latency_median_us=float(np.median(latencies)),
        reply_latency_p99_us=float(np.percentile(latencies, 99)),
        reply_latency_max_us=float(latencies.max()),
        answered=report["answered"],
        stale=report["stale"],
        slow=report["slow"],
    )
    return result


def fifo_allowed() -> bool:
    """Whether this process may take SCHED_FIFO (it gives it back at once)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (AttributeError, PermissionError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cycles-4ms", type=int, default=3000, help="cycles at 4 ms (IPO_FAST)")
    parser.add_argument("--cycles-12ms", type=int, default=2000, help="cycles at 12 ms (IPO)")
    parser.add_argument(
        "--realtime-priority", type=int, default=50, help="SCHED_FIFO priority of driver_fifo's loop"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--serve-echo", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_echo:
        serve_echo(args.serve_echo)
        return
    results: dict[str, Any] = {"cpus": os.cpu_count(), "load_before": os.getloadavg()[0]}
    modes = ("driver", "driver_fifo", "raw_echo") if fifo_allowed() else ("driver", "raw_echo")
    for name, cycle_time, cycles in (("4ms", 0.004, args.cycles_4ms), ("12ms", 0.012, args.cycles_12ms)):
        entry: dict[str, Any] = {"driver": run_driver(cycle_time, cycles, 0)}
        if "driver_fifo" in modes:
            entry["driver_fifo"] = run_driver(cycle_time, cycles, args.realtime_priority)
        entry["raw_echo"] = run_raw_echo(cycle_time, cycles)
        entry["rtt_median_ratio"] = entry["driver"]["rtt_median_us"] / entry["raw_echo"]["rtt_median_us"]
        results[f"cycle_{name}"] = entry
    results["load_after"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(results))
        return
    print(f"{results['cpus']} CPUs, load {results['load_before']:.2f} -> {results['load_after']:.2f}")
    for name in ("4ms", "12ms"):
        entry = results[f"cycle_{name}"]
        for mode in modes:
            r = entry[mode]
            line = (
                f"{name:>5} {mode:<11} cycles {r['cycles']:5d}  late {r['late']:4d} "
                f"({100 * r['late_fraction']:.2f} %)  rtt median {r['rtt_median_us']:6.0f} us  "
                f"p99 {r['rtt_p99_us']:6.0f} us  max {r['rtt_max_us']:6.0f} us"
            )
            if mode != "raw_echo":
                line += (
                    f"  reply median {r['reply_latency_median_us']:5.0f} us  "
                    f"p99 {r['reply_latency_p99_us']:6.0f} us  max {r['reply_latency_max_us']:6.0f} us"
                )
            print(line)
        print(f"{name:>5} driver / raw median round trip: {entry['rtt_median_ratio']:.2f}")


if __name__ == "__main__":
    main()
