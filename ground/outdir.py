"""A run's output directory: created, checked writable and locked for the run (``vtol-sim --out``).

The lock is ``flock(LOCK_EX | LOCK_NB)`` on ``DIR/.vtol-sim.lock``, held for as long as the run's process lives:
the kernel drops it when that process ends however it ends (SIGKILL included), so a later run never meets a
stale lock, while two live runs can never write into one directory. The lock file stays in the directory
(deleting a lock file that another process may be opening would let two runs hold "the" lock at once).
Failures are :class:`OutDirError` (cannot create or write: exit 4) and :class:`OutDirLocked` (another run holds
it: exit 5), each naming the directory (docs/decisions/ground.md GND-12).
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path
from types import TracebackType

__all__ = ["LOCK_NAME", "OutDirError", "OutDirLocked", "OutDirLock"]

LOCK_NAME = ".vtol-sim.lock"


class OutDirError(OSError):
    """The output directory cannot be created or written (the message names it and says why)."""

    def __str__(self) -> str:
        """The message alone (OSError's own string puts ``[Errno N]`` before it, a code no user needs)."""
        return self.strerror if self.strerror else super().__str__()


class OutDirLocked(RuntimeError):
    """Another live run holds the output directory."""


class OutDirLock:
    """Create ``path`` (and its parents), then hold its lock until :meth:`release` / the end of the ``with``.

    Raises (from :meth:`acquire`)
    ------
    OutDirError
        ``path`` exists and is not a directory, or it cannot be created, or files cannot be created in it.
    OutDirLocked
        Another process holds the lock.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fd = -1

    @property
    def held(self) -> bool:
        """True while the lock is held."""
        return self._fd >= 0

    def acquire(self) -> OutDirLock:
        """Create the directory and take its lock (see the class)."""
        if self.held:
            return self
        if self.path.exists() and not self.path.is_dir():
            raise OutDirError(errno.ENOTDIR, f"--out {self.path}: exists and is not a directory")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise OutDirError(exc.errno, f"--out {self.path}: cannot write there ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutDirLocked(f"--out {self.path}: another run is writing there (it holds {LOCK_NAME}); "
                               "wait for it to end or choose another directory") from None
        except OSError as exc:
            os.close(fd)
            raise OutDirError(exc.errno, f"--out {self.path}: cannot lock {LOCK_NAME} ({exc.strerror})") from None
        self._fd = fd
        return self

    def release(self) -> None:
        """Drop the lock (closing the descriptor releases it); later calls do nothing."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> OutDirLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()
