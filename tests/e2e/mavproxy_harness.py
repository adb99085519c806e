"""MAVProxy driven through its stdin, for the e2e tests: start it on a ground port (with extra command-line
arguments and start-up commands, e.g. signing), send console commands, wait (bounded) for lines it prints.

MAVProxy 1.8.75 is installed for the tests without its GUI dependencies (opencv, vtk):
``pip install --no-deps mavproxy==1.8.75`` plus pyserial, defusedxml and pynmeagps (the test extra and
``make test`` do this). Where it is absent the tests that need it are skipped, saying so.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator, Sequence

import pytest

REPO = Path(__file__).resolve().parents[2]
MISSING = ("MAVProxy is not installed: pip install --no-deps mavproxy==1.8.75 pyserial defusedxml pynmeagps "
           "(make test installs it)")


def available() -> bool:
    """Whether MAVProxy can be imported by this interpreter."""
    return importlib.util.find_spec("MAVProxy") is not None


class MavProxy:
    """One MAVProxy process listening on ``udpin:127.0.0.1:PORT``; its output collected line by line."""

    def __init__(self, port: int, log_path: Path, extra_args: Sequence[str] = (), commands: Sequence[str] = ()) -> None:
        argv = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--no-state",
                "--nowait", *extra_args]
        if commands:
            argv.append("--cmd=" + "; ".join(commands))
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   PYTHONUNBUFFERED="1")
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, cwd=log_path.parent, env=env, bufsize=1)
        self._reader = threading.Thread(target=self._read, name="mavproxy-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            # the console prompt ("MAV> ", "MANUAL> ") may prefix a line: keep the text after it
            text = re.sub(r"^(?:[A-Z_]+> )+", "", line.rstrip("\n"))
            self._log.write(line)
            self._log.flush()
            with self._cond:
                self.lines.append(text)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def mark(self) -> int:
        """The number of lines so far (wait for lines after it)."""
        with self._cond:
            return len(self.lines)

    def send(self, command: str) -> int:
        """Type ``command`` on MAVProxy's console; returns the mark before it."""
        mark = self.mark()
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def expect(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match[str]:
        """The first line after ``since`` matching ``pattern``; fails after ``timeout_s`` (or if MAVProxy exits)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines[since:]:
                    found = regex.search(line)
                    if found:
                        return found
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    tail = "\n".join(self.lines[-40:])
                    raise AssertionError(f"MAVProxy printed no line matching {pattern!r} within {timeout_s} s:\n{tail}")
                self._cond.wait(remaining)

    def poll(self, command: str, pattern: str, timeout_s: float, every_s: float = 1.0) -> re.Match[str]:
        """Send ``command`` again every ``every_s`` (waiting for its answer meanwhile) until a line matches
        ``pattern``; for console commands that print MAVProxy's copy of something still arriving."""
        deadline = time.monotonic() + timeout_s
        while True:
            mark = self.send(command)
            try:
                return self.expect(pattern, min(every_s, max(deadline - time.monotonic(), 0.01)), since=mark)
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise

    def output(self, since: int = 0) -> list[str]:
        with self._cond:
            return list(self.lines[since:])

    def close(self) -> None:
        """Stop MAVProxy (it keeps no state here, --no-state): end of its console input, which it takes as "quit"
        (0.3 s); SIGKILL if it lingers. (SIGTERM only sets its stop flag while its main thread stays blocked
        reading the console: it never exited by it, the kill came after a 2 s wait.)"""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:  # it has gone already (broken pipe)
                pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        self._log.close()


class MavProxyFactory:
    """Starts MAVProxy processes for one test and stops them all at teardown (see the ``mavproxy`` fixture)."""

    def __init__(self, tmp_path: Path) -> None:
        self._tmp = tmp_path
        self._started: list[MavProxy] = []

    def __call__(self, port: int, *extra_args: str, commands: Sequence[str] = ()) -> MavProxy:
        proxy = MavProxy(port, self._tmp / f"mavproxy_{len(self._started)}.log", extra_args, commands)
        self._started.append(proxy)
        return proxy

    def close(self) -> None:
        for proxy in self._started:
            proxy.close()


@pytest.fixture
def mavproxy(tmp_path: Path) -> Iterator[MavProxyFactory]:
    """``mavproxy(port, *extra_args, commands=[...])`` starts a MAVProxy on ``udpin:127.0.0.1:port``; all of them
    are stopped at teardown, pass or fail. Skips the test where MAVProxy is not installed."""
    if not available():
        pytest.skip(MISSING)
    factory = MavProxyFactory(tmp_path)
    try:
        yield factory
    finally:
        factory.close()
