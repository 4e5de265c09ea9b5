"""The policy node: newest frame in, Cartesian command with the frame's stamp out, reset per episode."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from bus_helpers import hub_and_peer, running, wait_for_subscriber, wait_until

from stack.bus.messages import CARTESIAN, EVENT, IMAGE, CameraImage, CartesianCommand
from stack.bus.node import Node
from stack.bus.policy_node import PolicyNode, PolicyNodeConfig


class CountingPolicy:
    """Moves along x by the frame's mean brightness; counts resets and the depth it saw."""

    def __init__(self) -> None:
        self.resets = 0
        self.depths: list[float | None] = []

    def __call__(self, image: CameraImage, depth: CameraImage | None) -> np.ndarray:
        self.depths.append(None if depth is None else float(depth.data[0, 0]))
        return np.array([float(image.data.mean()) / 255 * 0.01, 0.0, 0.0])

    def reset(self) -> None:
        self.resets += 1


@contextmanager
def policy_and_client(policy: Any, config: PolicyNodeConfig) -> Iterator[tuple[PolicyNode, Node]]:
    hub, peer = hub_and_peer()
    node = PolicyNode(policy, config, hub)
    client = Node("client", peer)
    with running(node, client):
        yield node, client


def commands_images_events(client: Node) -> tuple[list[CartesianCommand], Any, Any]:
    """The commands the client receives, and its image and event publishers, once the node hears them."""
    commands: list[CartesianCommand] = []
    client.subscribe(client.keys.cmd_cartesian, CARTESIAN, lambda s: commands.append(s.value))
    images = client.publisher(client.keys.camera_image, IMAGE)
    events = client.publisher(client.keys.events, EVENT)
    assert wait_for_subscriber(client.session, client.keys.camera_image)
    assert wait_for_subscriber(client.session, client.keys.events)
    return commands, images, events


def frame(value: int, stamp: float) -> CameraImage:
    return CameraImage(np.full((8, 8, 3), value, np.uint8), stamp)


def test_commands_carry_the_frame_stamp_and_depth_is_paired_by_stamp() -> None:
    policy = CountingPolicy()
    with policy_and_client(policy, PolicyNodeConfig(depth=True)) as (node, client):
        commands: list[CartesianCommand] = []
        client.subscribe(client.keys.cmd_cartesian, CARTESIAN, lambda s: commands.append(s.value))
        images = client.publisher(client.keys.camera_image, IMAGE)
        depths = client.publisher(client.keys.camera_depth, IMAGE)
        for key in (client.keys.camera_image, client.keys.camera_depth):
            assert wait_for_subscriber(client.session, key)
        assert wait_for_subscriber(node.node.session, client.keys.cmd_cartesian)
        images.put(frame(255, 1.0))
        depths.put(CameraImage(np.full((8, 8), 1.5, np.float32), 2.0))  # another stamp: no pair yet
        depths.put(CameraImage(np.full((8, 8), 0.75, np.float32), 1.0))
        assert wait_until(lambda: commands)
        assert commands[0].stamp == 1.0 and commands[0].delta[0] == 0.01
        assert policy.depths == [0.75]


def test_the_policy_resets_at_the_first_frame_of_an_episode() -> None:
    policy = CountingPolicy()
    with policy_and_client(policy, PolicyNodeConfig()) as (node, client):
        commands, images, events = commands_images_events(client)
        images.put(frame(10, 1.0))
        assert wait_until(lambda: len(commands) == 1)
        assert policy.resets == 0
        events.put({"event": "episode_start", "stamp": 5.0})
        assert wait_until(lambda: node._reset_stamp == 5.0)
        images.put(frame(10, 5.0))
        assert wait_until(lambda: len(commands) == 2)
        images.put(frame(10, 5.05))
        assert wait_until(lambda: len(commands) == 3)
        assert policy.resets == 1


def test_a_policy_that_returns_garbage_sends_nothing() -> None:
    with policy_and_client(lambda image, depth: np.array([np.nan, 0, 0]), PolicyNodeConfig()) as (
        node,
        client,
    ):
        # Raw samples, undecoded: a NaN command would be dropped by a validating subscriber.
        sent: list[bytes] = []
        client.session.declare_subscriber(
            client.keys.cmd_cartesian, lambda s: sent.append(s.payload.to_bytes())
        )
        assert wait_for_subscriber(node.node.session, client.keys.cmd_cartesian)
        assert wait_for_subscriber(client.session, client.keys.camera_image)
        client.publisher(client.keys.camera_image, IMAGE).put(frame(1, 1.0))
        assert wait_until(lambda: node.processed == 1)
        time.sleep(0.3)  # what it sent would be on its way
        assert sent == []


def test_each_frame_is_seen_once_and_only_in_its_episode() -> None:
    """A republished frame gets its command again without the policy (a frame stack would hold it
    twice); a frame from before the episode's start gets nothing."""
    policy = CountingPolicy()
    with policy_and_client(policy, PolicyNodeConfig()) as (node, client):
        commands, images, events = commands_images_events(client)
        events.put({"event": "episode_start", "stamp": 5.0})
        assert wait_until(lambda: node._episode_stamp == 5.0)
        images.put(frame(10, 5.0))
        assert wait_until(lambda: len(commands) == 1)
        images.put(frame(20, 5.05))
        assert wait_until(lambda: len(commands) == 2)
        images.put(frame(20, 5.05))  # the lockstep arm republishes its state
        assert wait_until(lambda: len(commands) == 3)
        assert commands[2].stamp == 5.05 and np.array_equal(commands[2].delta, commands[1].delta)
        images.put(frame(99, 1.1))  # from the episode before, late
        images.put(frame(30, 5.1))
        assert wait_until(lambda: len(commands) == 4)
        assert [c.stamp for c in commands] == [5.0, 5.05, 5.05, 5.1]
        assert len(policy.depths) == 3  # the policy ran on 5.0, 5.05 and 5.1 only


def test_colour_frames_without_depth_say_how_to_serve_a_colour_only_camera(caplog) -> None:
    """A policy trained on RGB-D behind the camera driver, which publishes colour only."""
    with policy_and_client(CountingPolicy(), PolicyNodeConfig(depth=True)) as (_, client):
        commands, images, _ = commands_images_events(client)
        with caplog.at_level(logging.WARNING):
            for stamp in range(25):
                images.put(frame(255, float(stamp)))
            assert wait_until(lambda: "without a depth frame" in caplog.text)
        assert commands == []
    assert "--depth" in caplog.text
    assert "serve a policy trained without depth (--obs-mode gray4)" in caplog.text
