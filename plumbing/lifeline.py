"""End this process when the process that started it dies, even by SIGKILL (``--lifeline-fd``).

The supervisor (``vtol-sim``) makes a pipe, keeps its write end and hands the read end to this process. Only the
supervisor holds the write end, so the read end reads end-of-file exactly when the supervisor is gone, however
it ended (the kernel closes a dead process's descriptors). A daemon thread blocks on that read; on EOF it sends
this process SIGTERM (the normal stop: the loop ends, the sockets are closed, the plant's truth log is completed)
and, should the process still run :data:`GRACE_S` later, ends it with :data:`EXIT_ORPHANED`. A supervisor that
died before this process started is seen the same way (the read returns EOF at once), so there is no window to
miss. docs/decisions/ground.md GND-11 says why a pipe and not ``prctl(PR_SET_PDEATHSIG)``.
"""

from __future__ import annotations

import logging
import os
import signal
import stat
import threading

from plumbing.exits import EXIT_ORPHANED

__all__ = ["watch_lifeline", "check_lifeline_fd", "GRACE_S", "EXIT_ORPHANED"]

LOGGER = logging.getLogger(__name__)
GRACE_S = 10.0


def check_lifeline_fd(fd: int) -> None:
    """Raise ValueError unless ``fd`` is an open pipe (the read end handed over by the supervisor)."""
    try:
        mode = os.fstat(fd).st_mode
    except OSError as exc:
        raise ValueError(f"--lifeline-fd {fd}: not an open file descriptor ({exc.strerror})") from None
    if not stat.S_ISFIFO(mode):
        raise ValueError(f"--lifeline-fd {fd}: not a pipe")


def _watch(fd: int) -> None:
    try:
        while os.read(fd, 4096):  # the supervisor never writes; data would just be ignored
            pass
    except OSError as exc:
        LOGGER.warning("lifeline %d unreadable (%s): treating the supervisor as gone", fd, exc)
    LOGGER.warning("supervisor gone (lifeline closed): stopping")
    os.kill(os.getpid(), signal.SIGTERM)
    threading.Event().wait(GRACE_S)
    LOGGER.error("still running %.0f s after the supervisor died: exiting", GRACE_S)
    os._exit(EXIT_ORPHANED)


def watch_lifeline(fd: int) -> threading.Thread:
    """Start the daemon thread that stops this process once ``fd`` (the lifeline's read end) reads EOF.

    Raises
    ------
    ValueError
        ``fd`` is not an open pipe.
    """
    check_lifeline_fd(fd)
    thread = threading.Thread(target=_watch, args=(fd,), name="lifeline", daemon=True)
    thread.start()
    return thread
