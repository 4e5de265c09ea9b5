"""Configuration of the RSI driver: where it listens, how fast the controller cycles, the limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stack.drivers.kuka_rsi.exceptions import RsiError
from stack.drivers.kuka_rsi.protocol import check_sen_type
from stack.robot.dh import JOINT_LIMITS


def parse_address(address: str) -> tuple[str, int]:
    """``"HOST:PORT"`` as ``(host, port)``.

    Raises:
        RsiError: for a missing or non-numeric port.

    """
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isascii() or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise RsiError(f"address {address!r} is not HOST:PORT, for example 0.0.0.0:59152")
    return host.strip("[]"), int(port)


@dataclass(frozen=True)
class RsiConfig:
    """The RSI driver's settings; they must match the controller's RSI ETHERNET configuration."""

    host: str = "0.0.0.0"
    """Address this computer receives ``<Rob>`` packets on (the controller's ``IP_NUMBER``)."""
    port: int = 59152
    """UDP port this computer receives ``<Rob>`` packets on (the controller's ``PORT``); 0: any free one."""
    sen_type: str = "ImFree"
    """``Type`` attribute of each ``<Sen>`` answer (the controller's ``SENTYPE``)."""
    cycle_time: float = 0.004
    """The controller's RSI cycle [s]: 0.004 with IPO_FAST, 0.012 with IPO."""
    max_step_deg: float = 0.1
    """Largest change of any axis correction from one answer to the next [deg]; 0.1 per 4 ms is 25 deg/s."""
    miss_limit: int = 25
    """Consecutive cycles without an answer after which the driver goes inactive and holds."""
    joint_lower: tuple[float, ...] = field(default_factory=lambda: tuple(float(v) for v in -JOINT_LIMITS))
    """Lower joint position limits A1..A6 [rad]; no correction ever leads below them."""
    joint_upper: tuple[float, ...] = field(default_factory=lambda: tuple(float(v) for v in JOINT_LIMITS))
    """Upper joint position limits A1..A6 [rad]; no correction ever leads above them."""
    connect_timeout: float = 5.0
    """How long ``connect`` waits for the first ``<Rob>`` packet [s]."""
    realtime_priority: int = 0
    """SCHED_FIFO priority (1..99) for the answering process; 0 keeps the normal scheduler."""
    latency_samples: int = 16384
    """How many of the latest reply latencies the driver keeps for ``latencies()``."""

    def __post_init__(self) -> None:
        check_sen_type(self.sen_type)
        if not 0 <= self.port <= 65535:
            raise RsiError(f"port {self.port} is out of 0..65535")
        if not 0 < self.cycle_time < math.inf:
            raise RsiError(f"cycle_time {self.cycle_time} s must be positive (0.004 or 0.012 on KRC4)")
        if not 0 < self.max_step_deg < math.inf:
            raise RsiError(f"max_step_deg {self.max_step_deg} must be positive and finite")
        if not 0 < self.connect_timeout < math.inf:
            raise RsiError(f"connect_timeout {self.connect_timeout} s must be positive and finite")
        if self.miss_limit < 1:
            raise RsiError(f"miss_limit {self.miss_limit} must be at least 1 cycle")
        lower, upper = np.asarray(self.joint_lower), np.asarray(self.joint_upper)
        if lower.shape != (6,) or upper.shape != (6,) or not np.all(lower < upper):
            raise RsiError("joint_lower and joint_upper need six values each with lower < upper [rad]")
        if not 0 <= self.realtime_priority <= 99:
            raise RsiError(f"realtime_priority {self.realtime_priority} is out of 0..99")
        if self.latency_samples < 1:
            raise RsiError("latency_samples must be at least 1")

    @property
    def ipoc_step(self) -> int:
        """IPOC increment per cycle: the controller stamps packets in milliseconds."""
        return max(1, round(self.cycle_time * 1000))
