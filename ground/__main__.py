"""``python -m ground gcs ...`` / ``python -m ground sim ...``: the ground station's two programs.

Same as ``python -m ground.gcs ...`` (vtol-gcs) and ``python -m ground.sim ...`` (vtol-sim).
"""

from __future__ import annotations

import sys
from typing import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch to vtol-gcs or vtol-sim; returns the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] not in ("gcs", "sim"):
        print("usage: python -m ground {gcs|sim} ...  (vtol-gcs / vtol-sim; add --help for either)", file=sys.stderr)
        return 2
    if args[0] == "gcs":
        from ground.gcs import main as gcs_main

        return gcs_main(args[1:])
    from ground.sim import main as sim_main

    return sim_main(args[1:])


if __name__ == "__main__":
    sys.exit(main())
