"""``python -m fcs``: the flight-control process (same as ``vtol-fcs``)."""

import sys

from fcs.cli import main

if __name__ == "__main__":
    sys.exit(main())
