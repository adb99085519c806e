"""vtol-fcs command line: a busy port and a bad lifeline are one-line errors with their exit codes."""

from __future__ import annotations

import socket

import pytest

from fcs.cli import EXIT_PORT_BUSY, EXIT_USAGE, main


def test_busy_simulation_port_exits_6_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        code = main(["--sim", f"udpin:127.0.0.1:{port}", "--log-level", "error"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_PORT_BUSY == 6
    assert lines == [f"vtol-fcs: error: simulation link udpin:127.0.0.1:{port}: port {port} is in use"]


def test_bad_lifeline_fd_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--lifeline-fd", "987", "--log-level", "error"]) == EXIT_USAGE
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--lifeline-fd 987: not an open file descriptor" in lines[0]
