"""Errors of the KUKA RSI driver."""

from stack.drivers.interface import DriverError


class RsiError(DriverError):
    """Root error of the RSI driver; the message says what went wrong and how to fix it."""


class RsiProtocolError(RsiError):
    """A packet that is not a valid RSI ``<Rob>`` or ``<Sen>`` document; the message names the defect."""
