"""The RSI driver against the controller emulator in its own process, over loopback UDP.

Every run is bounded: the emulator runs a fixed number of cycles and each wait has a deadline.
"""

import json
import multiprocessing
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from stack.drivers import JointCommand, LifecycleError, LifecycleState, make_driver
from stack.drivers.kuka_rsi import RsiConfig, RsiError
from stack.drivers.kuka_rsi.driver import RsiDriver
from stack.robot.dh import JOINT_LIMITS

ROOT = Path(__file__).resolve().parents[1]
START = np.array([10.0, -30.0, 100.0, 0.0, 20.0, 0.0])
MAX_STEP = 0.1
LOWER, UPPER = np.rad2deg(-JOINT_LIMITS), np.rad2deg(JOINT_LIMITS)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Run:
    """An emulator process and, once it ends, its summary and per-cycle records."""

    def __init__(self, process: subprocess.Popen[str], record: Path) -> None:
        self.process = process
        self.record_path = record
        self.summary: dict[str, Any] = {}
        self.records: dict[str, np.ndarray] = {}
        self.returncode: int | None = None

    def finish(self, timeout: float = 60.0) -> None:
        out, err = self.process.communicate(timeout=timeout)
        self.returncode = self.process.returncode
        assert out.strip(), f"the emulator printed no summary; its stderr:\n{err}"
        self.summary = json.loads(out.strip().splitlines()[-1])
        with np.load(self.record_path) as data:
            self.records = {key: data[key] for key in data.files}


@contextmanager
def emulator(
    port: int, tmp_path: Path, cycles: int, start: np.ndarray = START, **options: object
) -> Iterator[Run]:
    record = tmp_path / f"rsi-{port}.npz"
    args = [sys.executable, "-m", "stack.drivers.kuka_rsi.emulator", "--driver", f"127.0.0.1:{port}"]
    args += ["--cycles", str(cycles), "--json", "--record", str(record), "--wait-for-driver", "20"]
    args += ["--start-deg", *(str(v) for v in start)]
    for key, value in options.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    run = Run(process, record)
    try:
        yield run
    finally:
        if process.poll() is None and run.returncode is None:
            process.kill()
            process.communicate()


def driver_for(port: int, **options: Any) -> RsiDriver:
    options = {"max_step_deg": MAX_STEP, "connect_timeout": 20.0, **options}
    config = RsiConfig(host="127.0.0.1", port=port, **options)
    return RsiDriver(config=config)


def wait_until(condition: Any, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def command(target_deg: np.ndarray, gripper: float = 1.0) -> JointCommand:
    return JointCommand(np.deg2rad(target_deg), gripper)


def assert_within_limits(run: Run, start: np.ndarray = START) -> None:
    """No correction the controller received moved faster than the step, or led outside the ranges."""
    ipoc, corrections = run.records["answer_ipoc"], run.records["answer_correction"]
    order = np.argsort(ipoc)
    steps = np.abs(np.diff(corrections[order], axis=0)).max(axis=1)
    assert steps.max(initial=0.0) <= MAX_STEP + 1e-9, "two consecutive answers differ by more than the step"
    absolute = start + corrections
    assert np.all(absolute >= LOWER - 1e-9) and np.all(absolute <= UPPER + 1e-9)
    assert run.summary["max_step_deg"] <= MAX_STEP + 1e-9, "an applied correction moved faster than the step"
    applied = start + run.records["correction"]
    assert np.all(applied >= LOWER - 1e-9) and np.all(applied <= UPPER + 1e-9)


def test_drives_the_arm_to_a_target_and_holds(tmp_path: Path) -> None:
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=5000) as run:
        driver = driver_for(port)
        with driver:
            assert driver.state is LifecycleState.CONFIGURED
            state = driver.read_state()
            np.testing.assert_allclose(np.rad2deg(state.positions), START, atol=1e-9)
            with pytest.raises(LifecycleError, match="activate"):
                driver.send(command(START + 1.0))
            driver.activate()
            # A6 beyond its range: the command actually sent is clipped to it.
            target = START + np.array([4.0, -3.0, 2.0, 1.0, -2.0, 0.0])
            target[5] = 400.0
            sent = driver.send(command(target, gripper=2.0))
            assert sent.gripper == 1.0 and np.rad2deg(sent.positions[5]) == pytest.approx(UPPER[5])
            near = target.copy()
            near[5] = 12.0  # A6 only moves 12 deg in the time the others take to arrive
            driver.send(command(near, gripper=0.25))
            wait_until(lambda: np.allclose(np.rad2deg(driver.read_state().positions), near, atol=1e-3))
            # The velocity, from the last two packets, shows the arrival a cycle later.
            wait_until(lambda: np.abs(driver.read_state().velocities).max() < 1e-9, timeout=1.0)
            state = driver.read_state()
            assert state.gripper == 0.25 and state.stamp == pytest.approx(time.time(), abs=1.0)
            np.testing.assert_allclose(np.rad2deg(state.positions), near, atol=1e-3)
            driver.deactivate()
            assert driver.state is LifecycleState.INACTIVE
            held = driver.snapshot().correction
            with pytest.raises(LifecycleError):
                driver.send(command(START))
            time.sleep(0.1)
            np.testing.assert_array_equal(driver.snapshot().correction, held)
            report = driver.diagnostics()
            assert report["answered"] > 0 and report["tripped"] is False and report["malformed"] == 0
            # The loop goes on answering (holding) between the reads: one latency per answer.
            recorded = len(driver.latencies())
            assert report["answered"] <= recorded <= driver.diagnostics()["answered"]
        assert driver.state is LifecycleState.UNCONFIGURED
        run.finish()
    assert run.returncode == 2, "the emulator should stop RSI once the driver stops answering"
    assert "late answers" in run.summary["stopped"]
    assert_within_limits(run)
    np.testing.assert_allclose(run.records["aipos"][-1], near, atol=1e-3)
    # Moving at the limit: 0.1 deg per 4 ms cycle is 25 deg/s.
    speeds = np.abs(np.diff(run.records["aipos"], axis=0)).max(axis=1)
    assert speeds.max() == pytest.approx(MAX_STEP, abs=1e-6)


def test_registry_builds_the_driver() -> None:
    driver = make_driver("kuka_rsi", config=RsiConfig(port=0))
    assert isinstance(driver, RsiDriver) and driver.state is LifecycleState.UNCONFIGURED
    np.testing.assert_array_equal(driver.upper, JOINT_LIMITS)


def test_connect_without_a_controller_says_what_to_do() -> None:
    driver = driver_for(free_udp_port(), connect_timeout=0.5)
    with pytest.raises(RsiError, match=r"no <Rob> packet arrived .*\(RSI_ON\)"):
        driver.connect()
    assert driver.state is LifecycleState.UNCONFIGURED


def test_a_taken_port_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        with pytest.raises(RsiError, match=r"cannot listen .* choose a free port"):
            driver_for(taken.getsockname()[1]).connect()


def test_faults_never_break_the_limits_and_are_reported(tmp_path: Path) -> None:
    port = free_udp_port()
    start = np.array([165.0, -115.0, 100.0, 0.0, 20.0, 0.0])
    faults = {"drop": 0.04, "delay": 0.04, "duplicate": 0.04, "corrupt": 0.04, "drop_reply": 0.03, "seed": 7}
    with emulator(port, tmp_path, cycles=900, start=start, max_late=10_000, **faults) as run:
        # A miss limit no stall of a loaded machine reaches: this test is about the injected faults.
        with driver_for(port, miss_limit=1000) as driver:
            driver.activate()
            # Far targets, two beyond the ranges, so that the step and range limits bind throughout.
            target = start + np.array([300.0, -300.0, 30.0, -30.0, 30.0, -30.0])
            driver.send(command(target))
            run.finish()
            # The answering process may still be reading the last datagrams.
            wait_until(lambda: driver.diagnostics()["received"] >= run.summary["sent"], timeout=5.0)
            report: dict[str, Any] = driver.diagnostics()
    summary = run.summary
    assert summary["cycles"] == 900 and summary["stopped"] == ""
    assert (
        min(summary[key] for key in ("dropped", "delayed", "duplicated", "corrupted", "dropped_answers")) > 0
    )
    assert_within_limits(run, start)
    # Every datagram the driver received is accounted for, and each fault shows in its counter.
    assert report["received"] == summary["sent"]
    kinds = ("answered", "malformed", "duplicate", "out_of_order", "stale")
    assert report["received"] == sum(report[key] for key in kinds)
    assert report["malformed"] == summary["corrupted"]
    assert report["duplicate"] == summary["duplicated"]
    assert 0 < report["out_of_order"] <= summary["delayed"]
    assert report["missed"] >= summary["dropped"] + summary["corrupted"] - 1
    # The controller saw a late cycle for every packet lost, damaged, delayed or answered too late.
    assert summary["late"] >= summary["dropped"] + summary["corrupted"] + summary["dropped_answers"]
    assert report["tripped"] is False and report["controller_delay"] >= summary["late"] - 2
    # A1 and A2 stopped at their range limits; the others got where they were sent.
    final = start + run.records["correction"][-1]
    np.testing.assert_allclose(final[:2], [UPPER[0], LOWER[1]], atol=1e-4)
    np.testing.assert_allclose(final[2:], target[2:], atol=1e-6)


def test_goes_inactive_after_missed_cycles_and_holds(tmp_path: Path) -> None:
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=500, max_late=1000, outage_start=100, outage_cycles=40) as run:
        with driver_for(port, miss_limit=20) as driver:
            driver.activate()
            driver.send(command(START + 30.0))
            wait_until(lambda: driver.snapshot().tripped)
            with pytest.raises(LifecycleError, match="inactive"):
                driver.send(command(START + 30.0))
            assert driver.state is LifecycleState.INACTIVE
            report = driver.diagnostics()
            assert report["trips"] == 1 and report["following"] is False
            # Packets flow again after the outage; the answers hold while inactive.
            wait_until(lambda: driver.snapshot().consecutive_missed == 0 and driver.snapshot().ipoc > 0)
            held = driver.snapshot().correction
            time.sleep(0.2)
            np.testing.assert_array_equal(driver.snapshot().correction, held)
            # Activated again, it follows from where it holds.
            driver.activate()
            driver.send(command(START + 30.0))
            wait_until(lambda: driver.snapshot().correction.min() > held.min() + 1.0)
            run.finish()
    assert_within_limits(run)
    corrections = run.records["correction"]
    # During and after the outage until reactivation, the controller's correction stood still.
    after = corrections[100:140]
    np.testing.assert_array_equal(after, np.broadcast_to(after[0], after.shape))
    assert run.summary["outage"] == 40 and run.summary["late"] >= 40


def test_activate_refuses_when_the_link_is_down(tmp_path: Path) -> None:
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=50) as run:
        with driver_for(port, miss_limit=5) as driver:
            driver.activate()
            run.finish()  # the controller ran its cycles and went quiet
            wait_until(lambda: driver.snapshot().tripped)
            with pytest.raises(LifecycleError, match="link is down"):
                driver.activate()


def test_disconnects_and_connects_again_after_the_answering_process_died(tmp_path: Path) -> None:
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=3000, max_late=10_000) as run:
        driver = driver_for(port, miss_limit=1000)
        driver.connect()
        driver.activate()
        (loop,) = [p for p in multiprocessing.active_children() if p.name == "kuka-rsi-answer"]
        loop.kill()
        loop.join(5.0)
        with pytest.raises(RsiError, match="has ended"):
            driver.read_state()
        assert driver.state is LifecycleState.INACTIVE
        driver.disconnect()
        assert driver.state is LifecycleState.UNCONFIGURED
        driver.connect()
        with driver:
            wait_until(lambda: driver.diagnostics()["answered"] > 10)
        run.process.kill()


def test_activate_refuses_an_axis_outside_its_range_and_nothing_moves(tmp_path: Path) -> None:
    """Following from there would drive the axis to its range limit with no command sent."""
    port = free_udp_port()
    start = np.array([175.0, -30.0, 100.0, 0.0, -172.5, 0.0])
    with emulator(port, tmp_path, cycles=400, start=start, max_late=10_000) as run:
        with driver_for(port) as driver:
            with pytest.raises(LifecycleError, match="teach pendant") as refused:
                driver.activate()
            message = str(refused.value)
            assert "A1 at 175.0000 deg is outside its range -170.0000..170.0000 deg" in message
            assert "A5 at -172.5000 deg is outside its range -170.0000..170.0000 deg" in message
            assert "A2" not in message and "A3" not in message
            assert driver.state is LifecycleState.CONFIGURED
            time.sleep(0.3)
            np.testing.assert_array_equal(driver.snapshot().correction, np.zeros(6))
            np.testing.assert_allclose(np.rad2deg(driver.read_state().positions), start, atol=1e-9)
        run.finish()
    np.testing.assert_array_equal(run.records["answer_correction"], 0.0)
    np.testing.assert_allclose(run.records["aspos"], np.broadcast_to(start, run.records["aspos"].shape))


def kill_the_answering_process() -> None:
    (loop,) = [p for p in multiprocessing.active_children() if p.name == "kuka-rsi-answer"]
    loop.kill()
    loop.join(5.0)


def test_connecting_again_in_the_same_rsi_session_holds_the_arm(tmp_path: Path) -> None:
    """The controller still runs RSI: a zero correction would jump the arm back to where RSI started."""
    port = free_udp_port()
    with emulator(port, tmp_path, cycles=2500, max_late=10_000) as run:
        driver = driver_for(port, miss_limit=20)
        try:
            driver.connect()
            driver.activate()
            moved = START + np.array([5.0, 0.0, -3.0, 0.0, 1.0, 0.0])
            driver.send(command(moved))
            wait_until(lambda: np.allclose(np.rad2deg(driver.read_state().positions), moved, atol=1e-6))
            # The answering process dies; the driver's own message says to disconnect and connect.
            kill_the_answering_process()
            with pytest.raises(RsiError, match="disconnect and connect again"):
                driver.read_state()
            driver.disconnect()
            driver.connect()
            time.sleep(0.2)
            np.testing.assert_allclose(np.rad2deg(driver.read_state().positions), moved, atol=1e-6)
            snapshot = driver.snapshot()
            np.testing.assert_allclose(snapshot.reference, START, atol=1e-9)
            np.testing.assert_allclose(snapshot.commanded, moved, atol=1e-6)
            assert driver.snapshot().counters.missed > 0  # the gap counts as missed cycles
            # Activated again, it holds there, then follows from there.
            driver.activate()
            time.sleep(0.1)
            np.testing.assert_allclose(np.rad2deg(driver.read_state().positions), moved, atol=1e-6)
            further = moved + np.array([0.0, 2.0, 0.0, 0.0, 0.0, -1.0])
            driver.send(command(further))
            wait_until(lambda: np.allclose(np.rad2deg(driver.read_state().positions), further, atol=1e-6))
            # Disconnected in order this time, then connected again.
            driver.disconnect()
            driver.connect()
            time.sleep(0.2)
            np.testing.assert_allclose(np.rad2deg(driver.read_state().positions), further, atol=1e-6)
            np.testing.assert_allclose(driver.snapshot().commanded, further, atol=1e-6)
        finally:
            driver.disconnect()
        run.finish()
    # The controller's set-point never jumped: every answer and every cycle within the step.
    assert_within_limits(run)
    aspos = run.records["aspos"]
    assert np.abs(np.diff(aspos, axis=0)).max() <= MAX_STEP + 1e-9
    np.testing.assert_allclose(aspos[-1], further, atol=1e-6)


def test_connecting_to_a_new_rsi_session_starts_from_zero(tmp_path: Path) -> None:
    """RSI started anew, its IPOC forward as a KRC's clock runs: the old correction would jump the arm."""
    port = free_udp_port()
    driver = driver_for(port)
    with emulator(port, tmp_path, cycles=2000, max_late=10_000) as old:
        driver.connect()
        driver.activate()
        moved = START + np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        driver.send(command(moved))
        wait_until(lambda: np.allclose(np.rad2deg(driver.read_state().positions), moved, atol=1e-6))
        driver.disconnect()
        old.process.kill()
    # The new session starts where the old one left the arm, with its IPOC far on.
    with emulator(port, tmp_path, cycles=200, start=moved, max_late=10_000, ipoc_start=10**7) as run:
        with driver:
            time.sleep(0.2)
            snapshot = driver.snapshot()
            np.testing.assert_array_equal(snapshot.correction, np.zeros(6))
            np.testing.assert_allclose(snapshot.reference, moved, atol=1e-9)
        run.finish()
    np.testing.assert_array_equal(run.records["answer_correction"], 0.0)
    np.testing.assert_allclose(run.records["aspos"], np.broadcast_to(moved, run.records["aspos"].shape))
