"""``python -m fcs``: the flight-control process (same as ``vtol-fcs``)."""

import signal
import sys


def _main() -> int:
    from fcs.cli import main

    return main()


if __name__ == "__main__":
    # Until the CLI has installed its stop handlers, SIGINT ends the process quietly (as SIGTERM does), instead of a
    # KeyboardInterrupt traceback from whatever module was importing (vtol-sim stopping a process still starting).
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    sys.exit(_main())
