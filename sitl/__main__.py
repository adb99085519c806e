"""``python -m sitl``: the same as ``vtol-sitl`` (``sitl.cli.main``)."""

import signal
import sys

from plumbing import startup


def _main() -> int:
    with startup.paused():  # no garbage collection until the loop starts (plumbing/startup.py)
        from sitl.cli import main

        return main()


if __name__ == "__main__":
    # Until the CLI has installed its stop handlers, SIGINT ends the process quietly (as SIGTERM does), instead of a
    # KeyboardInterrupt traceback from whatever module was importing (vtol-sim stopping a process still starting).
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    sys.exit(_main())
