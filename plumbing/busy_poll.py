"""Lockstep's busy-poll window (docs/decisions/wire.md WIR-15), shared by the FCS and the plant, and what it tells
about the CPU it ran on (WIR-25).

:meth:`BusyPoll.spin` calls ``check`` without blocking until it returns something true or the window has passed,
yielding the CPU between calls. A wall-time gap of more than GAP_MAX_S between two polls of a spin is time the
thread lost to another one that held its CPU for a scheduler slice (a CPU hog, another run, the peer on the same
core); a thread that gives the CPU back at once, as the ground receiver beside the plant does after each datagram
(docs/decisions/timing.md TIM-13), leaves gaps of tens of microseconds. The counters go to the processes'
``--stats``: a slow lockstep run whose ``lost_ms`` is a large part of its flight shared its cores.
"""

from __future__ import annotations

import math
import os
import time
from typing import Callable, TypeVar

__all__ = ["BusyPoll", "GAP_MAX_S"]

T = TypeVar("T")

GAP_MAX_S = 500e-6  # a longer gap between two polls of a spin is time lost to another thread


class BusyPoll:
    """The busy-poll window of one lockstep loop (``window_s``; 0: never spin).

    ``clock`` (s) and ``yield_cpu`` are injectable for tests. Counters: ``spins``, ``contended`` (spins with a gap
    over GAP_MAX_S) and ``lost_s`` (those gaps' time).
    """

    def __init__(self, window_s: float, clock: Callable[[], float] = time.perf_counter,
                 yield_cpu: Callable[[], None] = os.sched_yield) -> None:
        self.window_s = window_s
        self._clock = clock
        self._yield = yield_cpu
        self.spins = 0
        self.contended = 0
        self.lost_s = 0.0

    def spin(self, check: Callable[[], T], limit_s: float = math.inf) -> T | None:
        """``check()`` until it returns something true or the window (at most ``limit_s``) has passed; its last
        result, or None without a window (0, or ``limit_s`` <= 0)."""
        if self.window_s <= 0.0 or limit_s <= 0.0:
            return None
        start_s = last_s = self._clock()
        end_s = start_s + min(self.window_s, limit_s)
        lost_s = 0.0
        while True:
            result = check()
            now_s = self._clock()
            if now_s - last_s > GAP_MAX_S:
                lost_s += now_s - last_s
            last_s = now_s
            if result or now_s >= end_s:
                break
            self._yield()  # a runnable thread on this core (the peer, another run) goes first
        self.spins += 1
        if lost_s > 0.0:
            self.contended += 1
            self.lost_s += lost_s
        return result

    def report(self) -> dict[str, float]:
        """The counters by name (the processes' ``--stats``)."""
        return {"spins": self.spins, "contended_spins": self.contended, "lost_ms": round(self.lost_s * 1e3, 3)}
