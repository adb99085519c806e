"""The exit codes of every command (vtol-fcs, vtol-sitl, vtol-gcs, vtol-sim and its campaigns): one table.

A supervisor reads a child's code (``ground.sim`` maps EXIT_OUTPUT and EXIT_PORT_BUSY of the plant or the FCS to
its own errors), so the processes must agree on them.
"""

from __future__ import annotations

__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_CHECK", "EXIT_OUTPUT", "EXIT_LOCKED", "EXIT_PORT_BUSY",
           "EXIT_INTERRUPTED", "EXIT_ORPHANED", "EXIT_STDOUT_LOST"]

EXIT_OK = 0
EXIT_FAILED = 1        # anything else that went wrong (the message says what)
EXIT_USAGE = 2         # bad arguments or configuration files (the message names the option, file or key)
EXIT_CHECK = 3         # vtol-sim --check: a violation, a missed final target or a rejected setpoint
EXIT_OUTPUT = 4        # an output cannot be written (bad --out, disk full); the message names the path
EXIT_LOCKED = 5        # vtol-sim: another run holds --out
EXIT_PORT_BUSY = 6     # a port of the instance is in use; the message names the port
EXIT_STDOUT_LOST = 120  # done, but stdout could not be flushed at the end (its reader gone): the interpreter's code
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_ORPHANED = EXIT_FAILED  # a child still running GRACE_S after its supervisor died (plumbing.lifeline)
