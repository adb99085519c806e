"""A stop request that also wakes a loop blocked in ``select`` (docs/decisions/timing.md TIM-9).

A Python signal handler runs when the blocking call it interrupted returns EINTR, and if the handler returns,
``select`` is called again with what is left of its timeout (PEP 475): a loop that waits on its sockets in slices
of 50 ms and whose handler only sets a ``threading.Event`` notices a SIGINT up to one slice later. A
:class:`StopEvent` is that event with a pipe: :meth:`set` also writes a byte, and a loop that puts the event in its
``select`` (:meth:`fileno`) wakes at once, whichever thread or handler set it.
"""

from __future__ import annotations

import os
import threading

__all__ = ["StopEvent"]


class StopEvent(threading.Event):
    """A ``threading.Event`` that is readable (:meth:`fileno`, for ``select``) once set; :meth:`close` frees the
    pipe. Setting it from a signal handler is safe: the handler runs in the main thread between bytecodes, and the
    write never blocks (a full pipe already wakes every reader)."""

    def __init__(self) -> None:
        super().__init__()
        self._read_fd, self._write_fd = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)

    def fileno(self) -> int:
        """The pipe's read end: readable from the first :meth:`set` on (never drained: it stays readable)."""
        return self._read_fd

    def set(self) -> None:
        super().set()
        try:
            os.write(self._write_fd, b"\x00")
        except OSError:  # full (already readable) or closed: the flag is what counts
            pass

    def close(self) -> None:
        """Close the pipe (the flag stays as it is)."""
        for fd in (self._read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self._read_fd = self._write_fd = -1
