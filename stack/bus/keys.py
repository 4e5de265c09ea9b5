"""Every key expression of the bus, under one namespace per robot (default ``stack/arm0``).

Like the zenoh-python examples, keys are constants in one place. ``Keys(namespace)`` joins the
suffixes below to a namespace; ``TOPICS`` says which codec (``stack.bus.messages.CODECS``) each
published key carries, so tools decode any key without knowing the node that sent it.

==================  ===========================================  ==========================
key suffix          ROS 2 type (CDR payload)                     who publishes
==================  ===========================================  ==========================
joint_states        sensor_msgs/msg/JointState                   arm node
camera/image        sensor_msgs/msg/Image, rgb8                  arm node (camera)
camera/depth        sensor_msgs/msg/Image, 32FC1 [m]             arm node (camera)
cmd/cartesian       geometry_msgs/msg/Vector3Stamped [m]         policy node
cmd/joint           sensor_msgs/msg/JointState (positions)       IK node
cmd/gripper         std_msgs/msg/Float64, 0 closed .. 1 open     policy or a script
target              geometry_msgs/msg/PointStamped [m]           arm node (episode start)
events              std_msgs/msg/String, JSON object             any node
estop               std_msgs/msg/Bool, true engages              any node, a user
srv/reset           queryable: String JSON in and out            arm node
srv/status          queryable: String JSON out                   arm node
srv/nodes/<name>    queryable: the node's counters, JSON         every node
nodes/<name>        liveliness token                             every node
==================  ===========================================  ==========================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from stack.bus.exceptions import BusConfigError

DEFAULT_NAMESPACE = "stack/arm0"
"""Namespace of the first (and usually only) robot."""

JOINT_STATES = "joint_states"
CAMERA_IMAGE = "camera/image"
CAMERA_DEPTH = "camera/depth"
CMD_CARTESIAN = "cmd/cartesian"
CMD_JOINT = "cmd/joint"
CMD_GRIPPER = "cmd/gripper"
TARGET = "target"
EVENTS = "events"
ESTOP = "estop"
SRV_RESET = "srv/reset"
SRV_STATUS = "srv/status"
NODES = "nodes"


@dataclass(frozen=True)
class Topic:
    """A published key and how its samples travel."""

    suffix: str
    """Key below the namespace, for example ``joint_states``."""
    codec: str
    """Name of its codec in ``stack.bus.messages.CODECS``."""
    control: bool = False
    """Part of the control path or safety: sent express at real-time priority, never dropped."""


TOPICS: dict[str, Topic] = {
    t.suffix: t
    for t in (
        Topic(JOINT_STATES, "joint_state", control=True),
        Topic(CAMERA_IMAGE, "image"),
        Topic(CAMERA_DEPTH, "image"),
        Topic(CMD_CARTESIAN, "cartesian", control=True),
        Topic(CMD_JOINT, "joint_command", control=True),
        Topic(CMD_GRIPPER, "gripper", control=True),
        Topic(TARGET, "target"),
        Topic(EVENTS, "event"),
        Topic(ESTOP, "estop", control=True),
    )
}
"""Key suffix -> topic, for every published (not queried) key."""

SERVICES: tuple[str, ...] = (SRV_RESET, SRV_STATUS)
"""Queryable key suffixes; requests and replies are JSON objects in ``std_msgs/msg/String``."""

_FIRST_CHUNKS = frozenset(s.split("/", 1)[0] for s in (*TOPICS, *SERVICES, NODES, "*", "**"))

_NAMESPACE = re.compile(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*")
_NODE_NAME = re.compile(r"[A-Za-z0-9_\-]+")


@dataclass(frozen=True)
class Keys:
    """The key expressions of one robot's namespace."""

    namespace: str = DEFAULT_NAMESPACE
    """Prefix of every key, for example ``stack/arm0``; chunks of letters, digits, ``_`` and ``-``."""

    def __post_init__(self) -> None:
        if not _NAMESPACE.fullmatch(self.namespace):
            raise BusConfigError(
                f"namespace {self.namespace!r} is not a plain key expression; use chunks of letters, "
                "digits, '_' or '-' separated by '/', without wildcards or a leading '/' "
                f"(for example {DEFAULT_NAMESPACE!r})"
            )

    def key(self, suffix: str) -> str:
        """The full key of ``suffix`` in this namespace."""
        return f"{self.namespace}/{suffix}"

    @property
    def joint_states(self) -> str:
        return self.key(JOINT_STATES)

    @property
    def camera_image(self) -> str:
        return self.key(CAMERA_IMAGE)

    @property
    def camera_depth(self) -> str:
        return self.key(CAMERA_DEPTH)

    @property
    def cmd_cartesian(self) -> str:
        return self.key(CMD_CARTESIAN)

    @property
    def cmd_joint(self) -> str:
        return self.key(CMD_JOINT)

    @property
    def cmd_gripper(self) -> str:
        return self.key(CMD_GRIPPER)

    @property
    def target(self) -> str:
        return self.key(TARGET)

    @property
    def events(self) -> str:
        return self.key(EVENTS)

    @property
    def estop(self) -> str:
        return self.key(ESTOP)

    @property
    def srv_reset(self) -> str:
        return self.key(SRV_RESET)

    @property
    def srv_status(self) -> str:
        return self.key(SRV_STATUS)

    @property
    def nodes(self) -> str:
        """Wildcard over every node's liveliness token."""
        return self.key(f"{NODES}/*")

    @property
    def everything(self) -> str:
        """Wildcard over every key of the namespace."""
        return self.key("**")

    def node(self, name: str) -> str:
        """Liveliness token key of node ``name``."""
        if not _NODE_NAME.fullmatch(name):
            raise BusConfigError(f"node name {name!r} must be letters, digits, '_' or '-'")
        return self.key(f"{NODES}/{name}")

    def node_status(self, name: str) -> str:
        """Key of node ``name``'s own status queryable (drop counters and the node's figures)."""
        self.node(name)
        return self.key(f"srv/{NODES}/{name}")

    def node_name(self, token_key: str) -> str:
        """The node name of a liveliness token key (inverse of :meth:`node`)."""
        return token_key.rsplit("/", 1)[-1]

    def suffix(self, key: str) -> str | None:
        """The suffix of ``key`` in this namespace, or None when ``key`` lies outside it."""
        prefix = self.namespace + "/"
        return key[len(prefix) :] if key.startswith(prefix) else None

    def topic(self, key: str) -> Topic | None:
        """The published topic of ``key``, or None for keys that are not in :data:`TOPICS`."""
        suffix = self.suffix(key)
        return TOPICS.get(suffix) if suffix is not None else None

    def resolve(self, name: str) -> str:
        """A key from a user's argument: a known suffix (``joint_states``) or a full key expression."""
        name = name.strip("/")
        if name.startswith(self.namespace + "/") or name == self.namespace:
            return name
        if name.split("/", 1)[0] in _FIRST_CHUNKS:
            return self.key(name)
        return name
