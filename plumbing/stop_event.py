"""A stop request that also wakes a loop blocked in ``select`` (docs/decisions/timing.md TIM-9).

A Python signal handler runs when the blocking call it interrupted returns EINTR, and if the handler returns,
``select`` is called again with what is left of its timeout (PEP 475): a loop that waits on its sockets in slices
of 50 ms and whose handler only sets a ``threading.Event`` notices a SIGINT up to one slice later. A
:class:`StopEvent` is that event with a pipe: :meth:`set` also writes a byte, and a loop that puts the event in its
``select`` (:meth:`fileno`) wakes at once, whichever thread or handler set it, and every later wait returns at
once too, until :meth:`clear`.
"""

from __future__ import annotations

import os
import threading
import weakref

__all__ = ["StopEvent"]


class StopEvent(threading.Event):
    """A ``threading.Event`` that is readable (:meth:`fileno`, for ``select``) once set; :meth:`close` frees the
    pipe. Setting it from a signal handler is safe: the handler runs in the main thread between bytecodes, and the
    write never blocks (a full pipe already wakes every reader)."""

    def __init__(self) -> None:
        super().__init__()
        self._read_fd, self._write_fd = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._close_fds = weakref.finalize(self, _close_all, self._read_fd, self._write_fd)  # also when collected
        self._close_fds.atexit = False  # not at exit: a daemon thread may still wait on it then

    def fileno(self) -> int:
        """The pipe's read end: readable from :meth:`set` on, until :meth:`clear`."""
        return self._read_fd

    def set(self) -> None:
        super().set()
        try:
            os.write(self._write_fd, b"\x00")
        except OSError:  # full (already readable) or closed: the flag is what counts
            pass

    def clear(self) -> None:
        """Unset the flag and drain the pipe (not readable again until the next :meth:`set`). For the owner only,
        while nothing can set it (before the loops that wait on it start again): a set racing the drain could leave
        the pipe readable with the flag unset."""
        super().clear()
        while True:
            try:
                if not os.read(self._read_fd, 4096):
                    return
            except OSError:  # empty (BlockingIOError) or closed
                return

    def close(self) -> None:
        """Close the pipe (the flag stays as it is); an event that is collected closes it too."""
        self._close_fds()
        self._read_fd = self._write_fd = -1


def _close_all(*fds: int) -> None:
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
