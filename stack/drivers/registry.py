"""Drivers chosen by name, so the arm node takes any of them with ``--driver NAME``."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from stack.drivers.interface import ArmDriver, DriverError

DRIVERS: dict[str, str] = {
    "sim": "stack.sim_dart.driver:SimDriver",
    "kuka_rsi": "stack.drivers.kuka_rsi.driver:RsiDriver",
}
"""Driver name -> ``module:Class``, imported only when chosen (the simulator needs dartpy)."""


def register_driver(name: str, target: str) -> None:
    """Make ``target`` (``module:Class``) available as driver ``name``."""
    DRIVERS[name] = target


def make_driver(name: str, **kwargs: object) -> ArmDriver:
    """Build the driver registered under ``name``.

    Raises:
        DriverError: for an unknown name, listing the known ones.

    """
    if name not in DRIVERS:
        raise DriverError(f"unknown driver {name!r}; choose one of {sorted(DRIVERS)}")
    module_name, class_name = DRIVERS[name].split(":")
    factory: Callable[..., ArmDriver] = getattr(importlib.import_module(module_name), class_name)
    return factory(**kwargs)
