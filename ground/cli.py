"""What the ground's command-line programs share: the usage error, the parser that raises it, and
argument parsing with logging set up (``vtol-gcs`` and ``vtol-sim``)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import re
import signal
import sys
import threading
from types import FrameType
from typing import Any, Callable, Iterator, Sequence

from plumbing.exits import EXIT_USAGE

__all__ = ["UsageError", "Parser", "parse_args"]


class UsageError(ValueError):
    """Bad command-line arguments or input files (exit 2)."""


_NEGATIVE_NUMBER = re.compile(r"^-(\d[\d_]*\.?[\d_]*|\.\d[\d_]*)([eE][-+]?\d[\d_]*)?$")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that raises :class:`UsageError` instead of exiting, so ``main`` returns the code, and
    that takes a negative number in exponent form (``--h-m -1e3``) as a value: argparse's own test for a negative
    number knows only ``-12`` and ``-1.5``, and took ``-1e3`` for an option."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        matcher = getattr(self, "_negative_number_matcher", None)  # argparse's own (CPython 3.11, 3.12; wider later)
        if matcher is not None and not matcher.match("-1e3"):
            self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace | int:
    """Parse ``argv`` and set up logging from its ``--log-level``; an exit code instead on bad usage or ``--help``.

    Returns
    -------
    argparse.Namespace | int
        The arguments, or EXIT_USAGE (the reason printed on stderr), or --help's exit code.
    """
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    return args


class Interrupted(Exception):
    """SIGINT / SIGTERM received while a command ran (the signal's name is the message): stop everything."""


class InterruptFlag:
    """The signal received inside :func:`signals_interrupt`, if any. The handler's raise is lost when the signal
    lands in code whose exceptions Python ignores (a garbage collector callback, such as dask's), so a long loop
    also calls :meth:`check` between its steps."""

    def __init__(self) -> None:
        self.name: str | None = None
        self.deferring = False

    def check(self) -> None:
        """Raise :class:`Interrupted` if a signal was received (whether or not its own raise got through)."""
        if self.name is not None:
            raise Interrupted(self.name)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """A block that a signal does not cut short: one received inside it is raised when the block ends (what
        must be done whole, or not at all, such as a campaign's row with its files)."""
        self.deferring = True
        try:
            yield
        finally:
            self.deferring = False
        self.check()


@contextlib.contextmanager
def signals_interrupt() -> Iterator[InterruptFlag]:
    """Inside the block SIGINT and SIGTERM raise :class:`Interrupted` (and set the flag it yields); the previous
    handlers come back after.

    Outside the main thread (where Python cannot install handlers) nothing is installed.
    """
    received = InterruptFlag()

    def handler(signum: int, frame: FrameType | None) -> None:
        received.name = signal.Signals(signum).name
        if not received.deferring:
            raise Interrupted(received.name)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def integer_option(flag: str, low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type`` for ``flag``: an integer in ``[low, high]`` (no upper bound when ``high`` is None),
    refused with ``FLAG must be an integer LOW..HIGH (got TEXT)`` (or ``>= LOW``)."""
    bounds = f">= {low}" if high is None else f"{low}..{high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{flag} must be an integer {bounds} (got {text!r})")
        return value

    return parse
