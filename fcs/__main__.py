"""``python -m fcs``: the flight-control process (same as ``vtol-fcs``).

The first HEARTBEAT (MAV_STATE_BOOT) goes out before anything heavy is imported (:mod:`fcs.mavlink.heartbeat`); the
garbage collector waits until the loop starts (:mod:`plumbing.startup`).
"""

import signal
import sys
from typing import NoReturn

from plumbing import startup
from plumbing.fast_exit import exit_without_teardown


def main() -> int:
    """Send the start-up HEARTBEAT, then run ``fcs.cli.main`` (which takes the links over)."""
    # Until the CLI has installed its stop handlers, SIGINT ends the process quietly (as SIGTERM does), instead of a
    # KeyboardInterrupt traceback from whatever module was importing (vtol-sim stopping a process still starting).
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    with startup.paused():  # no garbage collection until the loop starts (plumbing/startup.py)
        from fcs.mavlink.heartbeat import BootHeartbeat

        boot = BootHeartbeat.start(sys.argv[1:])
        from fcs.cli import main as cli_main

        return cli_main(boot=boot)


def console() -> NoReturn:
    """The ``vtol-fcs`` command: :func:`main`, then the process ends without the interpreter's teardown (its files
    and sockets are closed by then: plumbing/fast_exit.py)."""
    exit_without_teardown(main())


if __name__ == "__main__":
    console()
