"""``python -m sitl``: the same as ``vtol-sitl`` (``sitl.cli.main``)."""

import sys

from sitl.cli import main

if __name__ == "__main__":
    sys.exit(main())
