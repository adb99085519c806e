"""``python -m sitl``: the same as ``vtol-sitl`` (``sitl.cli.main``)."""

import signal
from typing import NoReturn

from plumbing import startup
from plumbing.fast_exit import exit_without_teardown


def _main() -> int:
    with startup.paused():  # no garbage collection until the loop starts (plumbing/startup.py)
        from sitl.cli import main

        return main()


def console() -> NoReturn:
    """The ``vtol-sitl`` command, as ``python -m sitl``: ``sitl.cli.main``, then the process ends without the
    interpreter's teardown (its files and sockets are closed by then: plumbing/fast_exit.py)."""
    # Until the CLI has installed its stop handlers, SIGINT ends the process quietly (as SIGTERM does), instead of a
    # KeyboardInterrupt traceback from whatever module was importing (vtol-sim stopping a process still starting).
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    exit_without_teardown(_main())


if __name__ == "__main__":
    console()
