"""A process ended without the interpreter's teardown (plumbing/fast_exit.py) still does what the interpreter's
end does that anyone can see: its non-daemon threads finish, its ``atexit`` functions run, its buffered output is
written, and its exit code is the one given; the stack's entry points end that way."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = """
import atexit, logging, sys, threading, time
from plumbing.fast_exit import exit_without_teardown

logging.basicConfig(stream=sys.stderr, format="%(message)s")
atexit.register(lambda: print("atexit ran", flush=False))
written = threading.Event()
worker = threading.Thread(target=lambda: (written.wait(), sys.stdout.write("thread finished\\n")))
worker.start()
sys.stdout.write("buffered, not flushed\\n")
written.set()  # the thread writes after this, and the exit must wait for it
logging.getLogger("x").warning("logged")
exit_without_teardown(int(sys.argv[1]))
"""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_threads_atexit_and_buffered_output_survive_and_the_code_is_kept() -> None:
    for code in (0, 3, 258):
        done = subprocess.run([sys.executable, "-c", CHILD, str(code)], cwd=REPO, capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == code & 0xFF
        assert done.stdout.splitlines() == ["buffered, not flushed", "thread finished", "atexit ran"]
        assert done.stderr.splitlines() == ["logged"]


def test_the_entry_points_end_without_teardown() -> None:
    """``python -m fcs`` / ``-m sitl`` / ``-m ground.sim`` and the console scripts go through the fast exit: a
    usage error still exits 2 with its message (a normal return of main)."""
    from ground import sim
    from fcs import __main__ as fcs_main
    from sitl import __main__ as sitl_main

    for module in (sim, fcs_main, sitl_main):
        assert "exit_without_teardown" in module.console.__code__.co_names, module.__name__
    sim, gcs = _free_udp_port(), _free_udp_port()  # the FCS's start-up heartbeat goes there, not to instance 0
    fcs_links = ["--sim", f"udpin:127.0.0.1:{sim}", "--gcs", f"udpout:127.0.0.1:{gcs}"]
    for module, args in (("fcs", fcs_links), ("sitl", []), ("ground.sim", ["run", "climb_step", "--allocator", "ca2",
                                                                           "--out", "unused"])):
        done = subprocess.run([sys.executable, "-m", module, *args, "--no-such-option"], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and "--no-such-option" in done.stderr, (module, done.stderr[-500:])



def test_a_success_whose_output_is_lost_exits_120_as_the_interpreter_does() -> None:
    """stdout that cannot be flushed at the end (a reader gone): a main that returned 0 exits 120, a failure keeps
    its code; a process started without stdout ends normally."""
    lost = ("import sys\nfrom plumbing.fast_exit import exit_without_teardown\n"
            "class Gone:\n    def write(self, text): return len(text)\n"
            "    def flush(self): raise BrokenPipeError(32, 'gone')\n"
            "sys.stdout = {stdout}\nexit_without_teardown({code})\n")
    for stdout, code, expected in (("Gone()", 0, 120), ("Gone()", 4, 4), ("None", 0, 0)):
        done = subprocess.run([sys.executable, "-c", lost.format(stdout=stdout, code=code)], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == expected and done.stderr == "", (stdout, code, done.stderr[-300:])
