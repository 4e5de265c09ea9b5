"""The driver interface that the simulator and every hardware driver implement."""

from stack.drivers.interface import (
    ArmDriver,
    DriverError,
    JointCommand,
    JointState,
    LifecycleError,
    LifecycleState,
)
from stack.drivers.registry import DRIVERS, make_driver, register_driver

__all__ = [
    "DRIVERS",
    "ArmDriver",
    "DriverError",
    "JointCommand",
    "JointState",
    "LifecycleError",
    "LifecycleState",
    "make_driver",
    "register_driver",
]
