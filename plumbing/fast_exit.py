"""The end of a process without the interpreter's teardown (docs/decisions/timing.md TIM-10).

After ``main`` returns, CPython joins the non-daemon threads, runs the ``atexit`` functions and flushes the
standard streams, then tears every module down and frees every object. In a process that has loaded compiled
kernels (numba, LLVM) the teardown is the slow part: a cold plant or FCS took 60-160 ms from its last line to its
exit, and `vtol-sim run` waits for both. :func:`finish_interpreter` does what the interpreter's end does that a
caller can see; :func:`exit_without_teardown` then ends the process at once with the exit code. For a ``main``
that has closed its files and sockets (the plant's and the FCS's do, in ``finally`` and ``with`` blocks).
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from typing import NoReturn

from plumbing.exits import EXIT_STDOUT_LOST

__all__ = ["exit_without_teardown", "finish_interpreter"]


def finish_interpreter() -> bool:
    """The interpreter's own end as a caller sees it: non-daemon threads joined, ``atexit`` functions run (logging's
    flush among them), ``stdout`` and ``stderr`` flushed; whether stdout could be flushed (a reader gone: as the
    interpreter, nothing more is done about it)."""
    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is not None:
        shutdown()
    atexit._run_exitfuncs()
    flushed = True
    for stream in (sys.stdout, sys.stderr):
        if stream is None:  # started without that descriptor
            continue
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a reader gone
            flushed = flushed and stream is not sys.stdout
    return flushed


def exit_without_teardown(code: int) -> NoReturn:
    """:func:`finish_interpreter`, then end the process with ``code`` (0-255, as ``sys.exit`` takes an int), or
    ``EXIT_STDOUT_LOST`` (plumbing/exits.py) for a success whose output could not be written, as the interpreter
    would."""
    flushed = finish_interpreter()
    code &= 0xFF
    os._exit(EXIT_STDOUT_LOST if code == 0 and not flushed else code)
