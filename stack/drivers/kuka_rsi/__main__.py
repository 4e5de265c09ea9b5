"""``python -m stack.drivers.kuka_rsi --rsi HOST:PORT [bus options]``: the arm node on a KUKA arm.

The bus node that owns the arm (``stack.bus.arm_node``) with ``RsiDriver`` in place of the
simulator: it publishes the joint states of the controller's ``<Rob>`` packets and hands joint
commands to the answering loop, which answers the controller every cycle. The bus options are the
simulator node's. On the controller, start the RSI program (axis corrections, absolute mode)
after this node is up: until then the controller counts late answers and stops RSI.
"""

from __future__ import annotations

import argparse
import sys

from stack import cli
from stack.drivers.interface import DriverError
from stack.drivers.kuka_rsi.config import RsiConfig, parse_address
from stack.drivers.kuka_rsi.driver import RsiDriver
from stack.drivers.kuka_rsi.exceptions import RsiError


def add_rsi_arguments(parser: argparse.ArgumentParser) -> None:
    """The RSI options; they must match the controller's RSI ETHERNET configuration."""
    defaults = RsiConfig()
    group = parser.add_argument_group("RSI (match the controller's RSI ETHERNET configuration)")
    group.add_argument(
        "--rsi",
        required=True,
        metavar="HOST:PORT",
        help="UDP address this computer receives <Rob> packets on (IP_NUMBER and PORT), e.g. 0.0.0.0:59152",
    )
    group.add_argument("--sen-type", default=defaults.sen_type, help="Type of each <Sen> answer (SENTYPE)")
    group.add_argument(
        "--cycle-time",
        type=float,
        default=defaults.cycle_time,
        help="RSI cycle [s]: 0.004 with IPO_FAST, 0.012 with IPO",
    )
    group.add_argument(
        "--max-step-deg",
        type=float,
        default=defaults.max_step_deg,
        help="largest change of an axis correction per cycle [deg] (the speed limit)",
    )
    group.add_argument(
        "--miss-limit",
        type=int,
        default=defaults.miss_limit,
        help="consecutive cycles without an answer after which the driver goes inactive and holds",
    )
    group.add_argument(
        "--realtime-priority",
        type=int,
        default=defaults.realtime_priority,
        help="SCHED_FIFO priority (1..99) of the answering process; 0 keeps the normal scheduler",
    )
    group.add_argument(
        "--connect-timeout",
        type=float,
        default=defaults.connect_timeout,
        help="how long to wait for the first <Rob> packet [s]",
    )


def rsi_config(args: argparse.Namespace) -> RsiConfig:
    """The driver's configuration from parsed options."""
    host, port = parse_address(args.rsi)
    return RsiConfig(
        host=host,
        port=port,
        sen_type=args.sen_type,
        cycle_time=args.cycle_time,
        max_step_deg=args.max_step_deg,
        miss_limit=args.miss_limit,
        realtime_priority=args.realtime_priority,
        connect_timeout=args.connect_timeout,
    )


def main(argv: list[str] | None = None) -> int:
    # The bus is imported here, not at module level: the answering process must start without it.
    from stack.bus.arm_node import add_arm_arguments, serve_arm

    parser = argparse.ArgumentParser(
        prog="python -m stack.drivers.kuka_rsi",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_rsi_arguments(parser)
    add_arm_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = rsi_config(args)
    except RsiError as error:  # a bad option value, as argparse's own
        parser.error(str(error))
    try:
        serve_arm(RsiDriver(config=config), args)
    # No controller, a failed link, an axis outside its range: the message says what to do.
    except DriverError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    cli.run(main)
