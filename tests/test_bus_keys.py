"""Key expressions: one namespace per robot, checked, and resolved from what a user types."""

from __future__ import annotations

import pytest
import zenoh

from stack.bus.exceptions import BusConfigError
from stack.bus.keys import SERVICES, TOPICS, Keys
from stack.bus.messages import CODECS


def test_default_keys_are_the_documented_ones() -> None:
    keys = Keys()
    assert keys.joint_states == "stack/arm0/joint_states"
    assert keys.camera_image == "stack/arm0/camera/image"
    assert keys.cmd_joint == "stack/arm0/cmd/joint"
    assert keys.srv_reset == "stack/arm0/srv/reset"
    assert keys.node("sim") == "stack/arm0/nodes/sim"
    assert keys.node_name(keys.node("sim")) == "sim"


def test_every_key_is_a_valid_zenoh_key_and_every_topic_has_a_codec() -> None:
    keys = Keys("lab/arm-2")
    for suffix in (*TOPICS, *SERVICES):
        assert str(zenoh.KeyExpr(keys.key(suffix))) == keys.key(suffix)
    assert zenoh.KeyExpr(keys.nodes).includes(keys.node("ik"))
    assert zenoh.KeyExpr(keys.everything).includes(keys.camera_depth)
    assert all(topic.codec in CODECS for topic in TOPICS.values())


@pytest.mark.parametrize("namespace", ["", "/stack", "stack/", "stack/*", "a//b", "stack/**", "a b", "x?y"])
def test_bad_namespaces_are_refused_with_the_rule(namespace: str) -> None:
    with pytest.raises(BusConfigError, match="namespace"):
        Keys(namespace)


def test_bad_node_names_are_refused() -> None:
    with pytest.raises(BusConfigError, match="node name"):
        Keys().node("a/b")


def test_resolve_takes_suffixes_and_full_keys() -> None:
    keys = Keys("robot7")
    assert keys.resolve("joint_states") == "robot7/joint_states"
    assert keys.resolve("/camera/**") == "robot7/camera/**"
    assert keys.resolve("robot7/events") == "robot7/events"
    assert keys.resolve("other/thing") == "other/thing"
    assert keys.topic("robot7/cmd/joint") == TOPICS["cmd/joint"]
    assert keys.topic("stack/arm0/cmd/joint") is None
