"""Fuzz every input key of the arm, IK and policy nodes while a lockstep episode runs.

Thousands of malformed, truncated, wrong-type, NaN and out-of-range samples go out over real Zenoh
sessions; each node must drop and count exactly those it receives, and the episode must end exactly
as the same episode run in one process. The estop key is not among them: a malformed estop engages
the stop, as it must (tests/test_bus_arm_node.py).
"""

from __future__ import annotations

import functools
import threading
from typing import Any

import numpy as np
import zenoh
from bus_fakes import FakeCameraArm, FakeTask, controller, episode_in_one_process, policy
from bus_helpers import hub_and_peer, wait_for_subscriber, wait_until

from stack.bus import messages as m
from stack.bus.arm_node import ArmNode, ArmNodeConfig, ClockMode
from stack.bus.exceptions import MessageError
from stack.bus.ik_node import IkNode
from stack.bus.node import Node, call
from stack.bus.policy_node import PolicyNode
from stack.drivers.interface import JointState

PER_KEY = 500
NAN = float("nan")


def _valid(codec: str, rng: np.random.Generator) -> bytes:
    q = rng.uniform(-1, 1, 6)
    return {
        "joint_state": lambda: m.JOINT_STATE.encode(JointState(q, np.zeros(6), 0.5, 1.0)),
        "joint_command": lambda: m.JOINT_COMMAND.encode(m.StampedJointCommand(q, 0.5, 1.0)),
        "cartesian": lambda: m.CARTESIAN.encode(m.CartesianCommand(q[:3] * 0.01, 1.0)),
        "gripper": lambda: m.GRIPPER.encode(0.5),
        "estop": lambda: m.ESTOP.encode(False),
        "image": lambda: m.IMAGE.encode(m.CameraImage(np.zeros((16, 16, 3), np.uint8), 1.0)),
        "event": lambda: m.EVENT.encode({"event": "fuzz"}),
    }[codec]()


def _bad_values(codec: str, rng: np.random.Generator) -> bytes:
    """A payload that encodes fine but holds NaN or an out-of-range value."""
    q = rng.uniform(-1, 1, 6)
    i = int(rng.integers(6))
    if codec in ("joint_state", "joint_command"):
        choice = rng.integers(3)
        if choice == 0:
            q[i] = NAN
        elif choice == 1:
            q[i] = float(rng.choice([-1, 1])) * rng.uniform(3.5, 1e6)
        gripper = 5.0 if choice == 2 else 0.5
        if codec == "joint_state":
            return m.JOINT_STATE.encode(JointState(q, np.zeros(6), gripper, 1.0))
        return m.JOINT_COMMAND.encode(m.StampedJointCommand(q, gripper, 1.0))
    if codec == "cartesian":
        delta = rng.uniform(-0.01, 0.01, 3)
        delta[i % 3] = NAN if rng.random() < 0.5 else rng.uniform(1.0, 1e3)
        return m.CARTESIAN.encode(m.CartesianCommand(delta, 1.0))
    if codec == "gripper":
        return m.GRIPPER.encode(float(rng.choice([NAN, -0.5, 1.5, 1e9, float("inf")])))
    if codec == "estop":
        return b"\x00\x01\x00\x00" + bytes([int(rng.integers(2, 256))])
    if codec == "image":
        depth = rng.uniform(0.5, 2.0, (8, 8)).astype(np.float32)
        depth[int(rng.integers(8)), int(rng.integers(8))] = NAN if rng.random() < 0.5 else -1.0
        return m.IMAGE.encode(m.CameraImage(depth, 1.0))
    return m.JSON.encode({"no_event_field": int(rng.integers(100))})


def invalid_samples(codec: str, count: int, rng: np.random.Generator) -> list[bytes]:
    """``count`` payloads that the codec must refuse: truncated, corrupt, other types, NaN, range."""
    decoder = m.CODECS[codec]
    others = [
        name for name in ("joint_state", "cartesian", "gripper", "estop", "image", "event") if name != codec
    ]
    samples: list[bytes] = []
    while len(samples) < count:
        kind = len(samples) % 5
        if kind == 0:  # truncated: every byte of these layouts is needed
            payload = _valid(codec, rng)
            samples.append(payload[: int(rng.integers(0, len(payload)))])
        elif kind == 1:  # another message type on this key
            other = str(rng.choice(others))
            if {other, codec} == {"joint_state", "joint_command"}:
                continue
            samples.append(_valid(other, rng))
        elif kind == 2:
            samples.append(_bad_values(codec, rng))
        elif kind == 3:  # not CDR at all
            samples.append(bytes([1 + int(rng.integers(255))]) + rng.bytes(int(rng.integers(0, 40))))
        else:  # random bytes behind a valid header; the rare valid draw is skipped
            payload = b"\x00\x01\x00\x00" + rng.bytes(int(rng.integers(0, 300)))
            try:
                decoder.decode(payload)
            except MessageError:
                samples.append(payload)
    for payload in samples:  # every sample above is one that a node must drop
        try:
            decoder.decode(payload)
        except MessageError:
            continue
        raise AssertionError(f"{codec} accepted a fuzz sample {payload[:40]!r}")
    return samples


def test_fuzz_on_every_input_key_is_dropped_counted_and_the_episode_is_unchanged() -> None:
    rng = np.random.default_rng(1234)
    hub, peer = hub_and_peer()
    driver = FakeCameraArm()
    arm = ArmNode(driver, ArmNodeConfig(clock=ClockMode.LOCKSTEP, watchdog=0.5), hub, task=FakeTask(driver))
    ik = IkNode(controller, bus=peer)
    pol = PolicyNode(policy, bus=peer)
    fuzzer = Node("fuzzer", peer)
    keys = fuzzer.keys
    ends: list[dict[str, Any]] = []
    fuzzer.subscribe(
        keys.events, m.EVENT, lambda s: ends.append(s.value) if s.value["event"] == "episode_end" else None
    )
    threads = [threading.Thread(target=node.run, kwargs={"duration": 120.0}) for node in (arm, ik, pol)]
    for thread in threads:
        thread.start()
    targets: dict[str, tuple[str, Node]] = {
        keys.cmd_joint: ("joint_command", arm.node),
        keys.joint_states: ("joint_state", ik.node),
        keys.cmd_cartesian: ("cartesian", ik.node),
        keys.cmd_gripper: ("gripper", ik.node),
        keys.camera_image: ("image", pol.node),
        keys.events: ("event", pol.node),
    }
    try:
        for key in targets:
            assert wait_for_subscriber(fuzzer.session, key)
        assert wait_until(lambda: _serves(fuzzer, keys.srv_reset))
        plan = [
            (key, payload)
            for key, (codec, _) in targets.items()
            for payload in invalid_samples(codec, PER_KEY, rng)
        ]
        order = rng.permutation(len(plan))
        reference = episode_in_one_process(5)

        def send(chunk: np.ndarray) -> None:
            for index in chunk:
                key, payload = plan[index]
                fuzzer.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            for _ in range(5):  # requests that do not decode are refused, and counted too
                for reply in fuzzer.session.get(keys.srv_reset, payload=rng.bytes(12), timeout=5.0):
                    assert reply.err is not None

        # Each chunk is still being delivered and dropped while the next episode runs.
        for episode, chunk in enumerate([*np.array_split(order, 10), np.array([], dtype=int)], start=1):
            send(chunk)
            call(fuzzer.session, keys.srv_reset, {"seed": 5}, timeout=10.0)
            assert wait_until(functools.partial(_ended, ends, episode), timeout=60)
            result = next(x for x in ends if x["episode"] == episode)
            assert result["q"] == reference["q"] and result["steps"] == reference["steps"]
            assert result["success"] is reference["success"]
        expected = {node: dict[str, int]() for _, node in targets.values()}
        for key, (_, node) in targets.items():
            expected[node][key] = PER_KEY
        expected[arm.node][keys.srv_reset] = 5 * 11

        def counted() -> bool:
            return all(
                node.drops.count(key) - _stale(node, key) == n
                for node, per in expected.items()
                for key, n in per.items()
            )

        assert wait_until(counted, timeout=30), {n.name: n.drops.snapshot() for n in expected}
        # The bus-level view agrees: each node's status service reports its counters.
        status = call(fuzzer.session, keys.node_status("ik"))
        assert status["drops"][keys.cmd_cartesian] == ik.node.drops.snapshot()[keys.cmd_cartesian]
        assert len(plan) == len(targets) * PER_KEY
    finally:
        arm.stop()
        ik.stop()
        pol.stop()
        for thread in threads:
            thread.join(10)
        for closable in (arm, ik, pol, fuzzer):
            closable.close()


def _ended(ends: list[dict[str, Any]], episode: int) -> bool:
    return any(x["episode"] == episode for x in ends)


def _stale(node: Node, key: str) -> int:
    return node.drops.snapshot().get(key, {}).get("stale", 0)


def _serves(node: Node, key: str) -> bool:
    try:
        call(node.session, key, {"seed": "probe"}, timeout=0.5)
    except Exception as error:  # only whether it answered matters here
        return "non-negative" in str(error)
    return True
