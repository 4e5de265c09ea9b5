"""The node base: typed publishing, checked subscribing, drop counters, services, liveliness."""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np
import pytest
from bus_helpers import hub_and_peer, wait_for_subscriber, wait_until

from stack.bus.exceptions import BusConfigError, BusError, Problem, ServiceError
from stack.bus.launch import alive_nodes, wait_for_nodes
from stack.bus.messages import CARTESIAN, GRIPPER, CartesianCommand
from stack.bus.node import HelpFormatter, Mailbox, Node, Received, ServiceRequest, call


@pytest.fixture
def pair():
    hub, peer = hub_and_peer()
    with Node("talker", hub) as talker, Node("listener", peer) as listener:
        yield talker, listener


def test_valid_samples_arrive_with_sequence_numbers_and_send_times(pair) -> None:
    talker, listener = pair
    got: list[Received[CartesianCommand]] = []
    listener.subscribe(listener.keys.cmd_cartesian, CARTESIAN, got.append)
    assert wait_for_subscriber(talker.session, talker.keys.cmd_cartesian)
    out = talker.publisher(talker.keys.cmd_cartesian, CARTESIAN)
    before = time.time_ns()
    for i in range(5):
        out.put(CartesianCommand(np.array([0.01 * i, 0.0, 0.0]), stamp=float(i)))
    assert wait_until(lambda: len(got) == 5)
    assert [r.seq for r in got] == [0, 1, 2, 3, 4]
    assert [r.value.stamp for r in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert all(r.sent_ns is not None and before <= r.sent_ns <= r.received_ns for r in got)
    assert got[0].key == talker.keys.cmd_cartesian


def test_samples_without_our_attachment_have_no_sequence_number(pair) -> None:
    talker, listener = pair
    got: list[Received[float]] = []
    key = talker.keys.cmd_gripper
    listener.subscribe(key, GRIPPER, got.append)
    assert wait_for_subscriber(talker.session, key)
    talker.session.put(key, GRIPPER.encode(0.5))
    talker.session.put(key, GRIPPER.encode(0.75), attachment=b"not ours")
    assert wait_until(lambda: len(got) == 2)
    assert [(r.key, r.value, r.seq, r.sent_ns) for r in got] == [
        (key, 0.5, None, None),
        (key, 0.75, None, None),
    ]
    assert "seq=None" in repr(got[0])


def test_bad_samples_are_dropped_counted_and_logged(pair, caplog) -> None:
    talker, listener = pair
    got: list[float] = []
    errors: list[Problem] = []
    listener.subscribe(
        listener.keys.cmd_gripper,
        GRIPPER,
        lambda r: got.append(r.value),
        on_error=lambda k, e: errors.append(e.problem),
    )
    key = talker.keys.cmd_gripper
    assert wait_for_subscriber(talker.session, key)
    caplog.set_level(logging.WARNING)
    for payload in (GRIPPER.encode(float("nan")), GRIPPER.encode(3.0), b"junk", GRIPPER.encode(0.25)):
        talker.session.put(key, payload)
    assert wait_until(lambda: len(got) == 1 and len(errors) == 3)
    assert got == [0.25]
    assert errors == [Problem.NAN, Problem.RANGE, Problem.DECODE]
    assert listener.drops.count(key) == 3
    assert listener.drops.count(key, Problem.NAN) == 1
    assert listener.drops.snapshot() == {key: {"nan": 1, "range": 1, "decode": 1}}
    assert "dropped a sample on stack/arm0/cmd/gripper: nan" in caplog.text


def test_a_failing_handler_is_counted_and_the_node_goes_on(pair) -> None:
    talker, listener = pair
    seen: list[float] = []

    def handler(sample: Received[float]) -> None:
        seen.append(sample.value)
        if sample.value > 0.5:
            raise RuntimeError("bug")

    listener.subscribe(listener.keys.cmd_gripper, GRIPPER, handler)
    assert wait_for_subscriber(talker.session, talker.keys.cmd_gripper)
    out = talker.publisher(talker.keys.cmd_gripper, GRIPPER)
    for value in (0.9, 0.1):
        out.put(value)
    assert wait_until(lambda: len(seen) == 2)
    assert listener.drops.count(problem=Problem.HANDLER) == 1


def test_services_reply_refuse_and_time_out(pair) -> None:
    server, client = pair
    later: list[ServiceRequest] = []

    def handler(request: ServiceRequest) -> None:
        if request.request.get("fail"):
            raise BusError("cannot do that: seed 5 is cursed")
        if request.request.get("later"):
            later.append(request)
            return
        request.reply({"echo": request.request})

    server.serve(server.keys.srv_reset, handler)
    assert wait_until(lambda: _answers(client, server.keys.srv_reset))
    assert call(client.session, client.keys.srv_reset, {"seed": 5}) == {"echo": {"seed": 5}}
    with pytest.raises(ServiceError, match="seed 5 is cursed"):
        call(client.session, client.keys.srv_reset, {"fail": True})
    answer: list[dict] = []
    thread = threading.Thread(
        target=lambda: answer.append(call(client.session, client.keys.srv_reset, {"later": 1}))
    )
    thread.start()
    assert wait_until(lambda: later)
    later[0].reply({"done": True})
    thread.join(5)
    assert answer == [{"done": True}]
    started = time.monotonic()
    with pytest.raises(ServiceError, match="no reply"):
        call(client.session, "stack/arm0/srv/nothing_here", timeout=0.5)
    assert time.monotonic() - started < 3.0


def _answers(client: Node, key: str) -> bool:
    try:
        call(client.session, key, {"probe": 1}, timeout=0.5)
    except ServiceError:
        return False
    return True


def test_every_node_reports_its_counters_and_shows_while_alive() -> None:
    hub, peer = hub_and_peer()
    with Node("watcher", hub) as watcher:
        node = Node("worker", peer)
        node.info = lambda: {"figure": 42}
        wait_for_nodes(watcher.session, watcher.keys, ["worker", "watcher"], timeout=10)
        assert wait_until(lambda: _answers(watcher, watcher.keys.node_status("worker")))
        status = call(watcher.session, watcher.keys.node_status("worker"))
        assert status == {"node": "worker", "drops": {}, "figure": 42}
        node.close()
        assert wait_until(lambda: "worker" not in alive_nodes(watcher.session, watcher.keys), timeout=10)
        with pytest.raises(BusError, match="worker"):
            wait_for_nodes(watcher.session, watcher.keys, ["worker"], timeout=0.5)


def test_a_bad_node_name_is_refused_before_the_port_is_taken() -> None:
    hub, _ = hub_and_peer()
    with pytest.raises(BusConfigError, match="node name 'bad name'"):
        Node("bad name", hub)
    with Node("good", hub) as node:  # the same listen endpoint: free again
        assert node.name == "good"


def test_mailbox_keeps_the_newest_item() -> None:
    box: Mailbox[int] = Mailbox()
    assert box.get(timeout=0.01) is None
    for i in range(3):
        box.put(i)
    assert box.get(0.0) == 2
    assert box.overwritten == 2
    threading.Timer(0.05, box.put, args=(7,)).start()
    assert box.get(timeout=5) == 7


def test_help_shows_each_default_once_and_no_empty_ones() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter)
    parser.add_argument("--rate", type=float, default=50.0, help="loop rate [Hz]")
    parser.add_argument("--name", default="arm", help="node name (default: arm, or the driver's)")
    parser.add_argument("--logs", help="folder of the logs")
    parser.add_argument("--quiet", action="store_true", help="less output")
    text = " ".join(parser.format_help().split())
    assert "loop rate [Hz] (default: 50.0)" in text
    assert text.count("default") == 2
    assert "None" not in text and "False" not in text


def test_a_nodes_help_names_its_defaults_once() -> None:
    from stack.bus.ik_node import parser

    text = " ".join(parser().format_help().split())
    assert "(default: None)" not in text and "(default: [])" not in text
    assert text.count("stack/arm0") == 1
    assert "control period [s] (default: 0.05)" in text
