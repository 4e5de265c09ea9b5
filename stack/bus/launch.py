"""Starting nodes as processes and waiting for them: what a launcher and the tests share.

Each node gets its own listen port and connects to the nodes started before it, so the
processes form a full mesh on loopback without multicast. :func:`wait_for_nodes` watches the
liveliness tokens until every node has joined.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from stack.bus.exceptions import BusError
from stack.bus.keys import Keys


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now on ``host`` (the system's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def free_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<free port>``."""
    return f"tcp/{host}:{free_port(host)}"


def alive_nodes(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> set[str]:
    """Names of the nodes whose liveliness tokens are up now."""
    replies = session.liveliness().get(keys.nodes, timeout=timeout)
    return {keys.node_name(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None}


def wait_for_nodes(session: zenoh.Session, keys: Keys, names: Sequence[str], timeout: float = 10.0) -> None:
    """Return once every node in ``names`` is alive.

    Raises:
        BusError: naming the nodes still missing after ``timeout`` [s].
    """
    deadline = time.monotonic() + timeout
    missing = set(names)
    while time.monotonic() < deadline:
        wait = min(1.0, max(0.1, deadline - time.monotonic()))
        missing = set(names) - alive_nodes(session, keys, timeout=wait)
        if not missing:
            return
        time.sleep(0.05)
    raise BusError(
        f"nodes {sorted(missing)} did not join the bus within {timeout} s; check their logs and endpoints"
    )


@dataclass
class NodeProcess:
    """One node running as a child process; its output goes to ``log`` when given."""

    name: str
    """The node's name on the bus."""
    argv: list[str]
    """Command line after the interpreter, for example ``["-m", "stack.sim_dart.run", ...]``."""
    log: Path | None = None
    """File for the child's stdout and stderr (None: inherit)."""
    process: subprocess.Popen[bytes] | None = field(default=None, init=False)

    def start(self, env: dict[str, str] | None = None) -> NodeProcess:
        output = self.log.open("wb") if self.log is not None else None
        self.process = subprocess.Popen(
            [sys.executable, *self.argv],
            stdout=output,
            stderr=subprocess.STDOUT if output is not None else None,
            env={**os.environ, **(env or {})},
        )
        if output is not None:
            output.close()
        return self

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        """Kill at once (SIGKILL), as a crash would."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask to stop (SIGINT), then kill after ``timeout`` [s]; returns the exit code."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.process.returncode
