"""The Zenoh message bus: keys, ROS 2 CDR messages, sessions, nodes, safety, and tools.

Importing it loads neither the simulator nor torch; the IK is imported only by ``IkQpController``.
"""

from stack.bus.exceptions import BusConfigError, BusError, MessageError, Problem, ServiceError
from stack.bus.keys import DEFAULT_NAMESPACE, TOPICS, Keys, Topic
from stack.bus.messages import (
    CODECS,
    CameraImage,
    CartesianCommand,
    Codec,
    Limits,
    StampedJointCommand,
    TargetPosition,
)
from stack.bus.node import Mailbox, Node, Received, ServiceRequest, TypedPublisher, call, configure_logging
from stack.bus.safety import EstopLatch, Watchdog
from stack.bus.session import BusConfig, add_bus_arguments, bus_arguments, bus_config_from_args, open_session

__all__ = [
    "CODECS",
    "DEFAULT_NAMESPACE",
    "TOPICS",
    "BusConfig",
    "BusConfigError",
    "BusError",
    "CameraImage",
    "CartesianCommand",
    "Codec",
    "EstopLatch",
    "Keys",
    "Limits",
    "Mailbox",
    "MessageError",
    "Node",
    "Problem",
    "Received",
    "ServiceError",
    "ServiceRequest",
    "StampedJointCommand",
    "TargetPosition",
    "Topic",
    "TypedPublisher",
    "Watchdog",
    "add_bus_arguments",
    "bus_arguments",
    "bus_config_from_args",
    "call",
    "configure_logging",
    "open_session",
]
