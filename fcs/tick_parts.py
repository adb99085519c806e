"""Where a real-time tick's time goes: wall and thread CPU time per part of the tick (measurement only).

Off unless the environment names a file (``VTOL_TICK_PARTS=/path/parts.json``, tools/bench_realtime.py sets it):
then :func:`fcs.mavlink.runtime.FcsRuntime.run_realtime` calls :meth:`TickParts.mark` after each part of every
tick and writes, when the loop ends, per part the median / p99 / mean of its wall time (``perf_counter_ns``) and of
this thread's CPU time (``thread_time_ns``: time the thread was preempted is not in it), and the process's CPU time
over the loop's wall time. Part 0 is the wait before the tick (sleep, and any spin: its CPU time is the spin's).
A mark costs two clock reads and two appends; the loop without the variable runs no mark at all.

With ``VTOL_TICK_CALLS=1`` as well, every Python and C function call of the loop's thread is counted per part
(``sys.setprofile``; the summary's ``calls_per_tick``): the hook slows every call, so such a run gives the counts,
not the times. A part's cost after the tick's sleep grows with what it touches, and its calls are a measure of that
(docs/decisions/timing.md TIM-8).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CALLS_VAR", "ENV_VAR", "TickParts"]

ENV_VAR = "VTOL_TICK_PARTS"
CALLS_VAR = "VTOL_TICK_CALLS"


class TickParts:
    """Per-tick wall and CPU time stamps at named marks; the part between two marks is named by the later one.

    Parameters
    ----------
    names
        The parts in tick order; ``names[0]`` ends at the tick's wake-up (it is the wait), the last one ends the
        tick's work.
    out
        Where :meth:`write` puts the summary (JSON).
    count_calls
        Also count the calls of this thread per part (module docstring; :meth:`write` stops the counting).
    """

    def __init__(self, names: tuple[str, ...], out: Path, count_calls: bool = False) -> None:
        self.names = names
        self.out = out
        self._wall: list[int] = []
        self._cpu: list[int] = []
        self._started_wall = time.perf_counter_ns()
        self._started_process = time.process_time_ns()
        self._wall.append(self._started_wall)
        self._cpu.append(time.thread_time_ns())
        self.counts: dict[str, int] = {}
        self._part = 0  # the part now running: 0 (the wait) until the first mark
        self._calls: list[int] | None = None
        if count_calls:
            self._calls = [0] * len(names)
            sys.setprofile(self._profile)

    def _profile(self, frame: Any, event: str, arg: object) -> None:
        """Count a call of the loop's code, not the recorder's own: a "call" event's frame is the callee (a mark or a
        count), a "c_call" event's the caller (what a mark or a count calls)."""
        if (event == "call" or event == "c_call") and frame.f_code not in _OWN_CODE:
            self._calls[self._part] += 1  # type: ignore[index]

    def count(self, name: str) -> None:
        """One more of ``name`` (reported with the parts)."""
        self.counts[name] = self.counts.get(name, 0) + 1

    @classmethod
    def from_environment(cls, names: tuple[str, ...]) -> TickParts | None:
        """A recorder when :data:`ENV_VAR` names a file, else None."""
        path = os.environ.get(ENV_VAR)
        return cls(names, Path(path), os.environ.get(CALLS_VAR, "") not in ("", "0")) if path else None

    def mark(self) -> None:
        """The current part ends now."""
        self._wall.append(time.perf_counter_ns())
        self._cpu.append(time.thread_time_ns())
        self._part = (self._part + 1) % len(self.names)

    def summary(self) -> dict[str, object]:
        """Per part: ticks, wall and CPU median / p99 / mean (us); and the process's CPU share of the loop."""
        n_parts = len(self.names)
        ticks = (len(self._wall) - 1) // n_parts
        used = 1 + ticks * n_parts
        wall = np.diff(np.asarray(self._wall[:used], dtype=np.int64)).reshape(ticks, n_parts) / 1e3
        cpu = np.diff(np.asarray(self._cpu[:used], dtype=np.int64)).reshape(ticks, n_parts) / 1e3
        parts: dict[str, dict[str, float]] = {}
        for i, name in enumerate(self.names):
            parts[name] = _stats(wall[:, i], cpu[:, i])
        work = slice(1, n_parts)  # everything after the wake-up
        parts["tick (all but the wait)"] = _stats(wall[:, work].sum(axis=1), cpu[:, work].sum(axis=1))
        elapsed_ns = time.perf_counter_ns() - self._started_wall
        process_ns = time.process_time_ns() - self._started_process
        summary: dict[str, object] = {"ticks": ticks, "parts_us": parts, "counts": self.counts,
                                      "loop_wall_s": elapsed_ns * 1e-9, "process_cpu_s": process_ns * 1e-9,
                                      "process_cpu_share": process_ns / max(elapsed_ns, 1)}
        if self._calls is not None:
            summary["calls_per_tick"] = {name: n / max(ticks, 1) for name, n in zip(self.names, self._calls)}
        return summary

    def write(self) -> None:
        """Write :meth:`summary` to the file named at creation (nothing when no tick was marked); the call
        counting stops."""
        if self._calls is not None:
            sys.setprofile(None)
        if len(self._wall) > len(self.names):
            self.out.write_text(json.dumps(self.summary(), indent=1) + "\n")


_OWN_CODE = frozenset({TickParts.mark.__code__, TickParts.count.__code__})  # what the call count leaves out


def _stats(wall_us: np.ndarray, cpu_us: np.ndarray) -> dict[str, float]:
    if wall_us.size == 0:
        return {}
    return {"wall_p50": float(np.median(wall_us)), "wall_p99": float(np.percentile(wall_us, 99)),
            "wall_mean": float(np.mean(wall_us)), "cpu_p50": float(np.median(cpu_us)),
            "cpu_p99": float(np.percentile(cpu_us, 99)), "cpu_mean": float(np.mean(cpu_us))}
