"""The entry points' exit (stack.cli): main's status, and a quiet one when stdout's reader has gone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from cli_helpers import ROOT

from stack import cli


def run_with_closed_stdout(*args: str) -> subprocess.CompletedProcess[str]:
    """``python args`` whose stdout is a pipe that nobody reads any more (``| head`` once it has quit)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run(
            [sys.executable, *args],
            cwd=ROOT,
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)


@pytest.mark.parametrize("module", ["stack.policy.train", "stack.drivers.kuka_rsi.emulator"])
def test_help_into_a_closed_pipe_exits_without_a_traceback(module: str) -> None:
    """tyro prints the help itself: without stack.cli, `--help | head` ends in a BrokenPipeError traceback."""
    out = run_with_closed_stdout("-m", module, "--help")
    assert out.returncode == cli.READER_GONE
    assert out.stderr == ""


def test_output_after_the_reader_has_gone_exits_without_a_traceback() -> None:
    out = run_with_closed_stdout("-c", "from stack import cli; cli.run(lambda: print('x' * 100_000))")
    assert (out.returncode, out.stderr) == (cli.READER_GONE, "")


@pytest.mark.parametrize(
    ("body", "status"),
    [("return 3", 3), ("return None", 0), ("raise SystemExit(4)", 4), ("print('ok'); return 0", 0)],
)
def test_run_exits_with_mains_status(body: str, status: int) -> None:
    code = f"from stack import cli\ndef main():\n    {body}\ncli.run(main)\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == status, out.stderr
    assert out.stderr == ""


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        # nan never ends a wait: echo spun a core at 100 % and ignored SIGTERM.
        ("stack.bus.tools.echo", ["joint_states", "--duration", "nan"], "must be a finite number of seconds"),
        (
            "stack.bus.tools.record",
            ["/tmp/never.mcap", "--duration", "inf"],
            "must be a finite number of seconds",
        ),
        ("stack.policy.serve", ["--duration", "-1"], "must be a finite number of seconds"),
        ("stack.bus.ik_node", ["--log-level", "nope"], "'nope' is not a logging level"),
        # A bus option that cannot be used: one line from every node and tool, not a traceback.
        ("stack.bus.tools.echo", ["joint_states", "--listen", "tcp/notahost", "--duration", "1"], "error: "),
        ("stack.bus.ik_node", ["--namespace", "a b", "--duration", "1"], "error: "),
    ],
)
def test_bad_run_and_bus_options_are_one_line_usage_errors(
    module: str, args: list[str], message: str
) -> None:
    done = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == cli.USAGE, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert not os.path.exists("/tmp/never.mcap")
