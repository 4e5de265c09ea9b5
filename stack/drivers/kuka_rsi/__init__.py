"""A driver for KUKA KR arms through the Robot Sensor Interface (Ethernet RSI, XML over UDP).

``python -m stack.drivers.kuka_rsi --rsi HOST:PORT`` runs the bus node that owns the arm with this
driver; ``python -m stack.drivers.kuka_rsi.emulator`` plays the controller for tests.
"""

from stack.drivers.kuka_rsi.config import RsiConfig, parse_address
from stack.drivers.kuka_rsi.exceptions import RsiError, RsiProtocolError

__all__ = ["RsiConfig", "RsiError", "RsiProtocolError", "parse_address"]
