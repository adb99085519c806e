"""Lockstep timeline stamps of the FCS and the plant (measurement only; docs/decisions/timing.md TIM-6).

Off unless the environment names a folder (``VTOL_STEP_TRACE=/path/dir``): then each process's lockstep loop calls
:meth:`StepTrace.mark` with a point's index at fixed points of every step (the FCS: state in, stepped, answered,
telemetry sent, back to waiting; the plant: state ready, state sent, answer in) and writes, when the loop ends,
``<role>-<pid>.npy``: one row ``(point, perf_counter_ns)`` per mark, and ``<role>-<pid>.json`` with the points'
names. ``time.perf_counter_ns`` is CLOCK_MONOTONIC on Linux, one clock for every process of the machine, so the two
processes' stamps merge into one timeline. A mark costs one clock read and two list appends (~0.2 us); without the
variable the loops hold no recorder and run no mark.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

__all__ = ["ENV_VAR", "StepTrace"]

ENV_VAR = "VTOL_STEP_TRACE"


class StepTrace:
    """Stamps at numbered points of a process's loop.

    Parameters
    ----------
    role
        ``"fcs"`` or ``"plant"`` (the files' prefix).
    points
        The points' names; :meth:`mark` takes an index into them.
    folder
        Where :meth:`write` puts the two files (created when missing).
    """

    def __init__(self, role: str, points: tuple[str, ...], folder: Path) -> None:
        self.role = role
        self.points = points
        self.folder = folder
        self._point: list[int] = []
        self._ns: list[int] = []

    @classmethod
    def from_environment(cls, role: str, points: tuple[str, ...]) -> StepTrace | None:
        """A recorder when :data:`ENV_VAR` names a folder, else None."""
        folder = os.environ.get(ENV_VAR)
        return cls(role, points, Path(folder)) if folder else None

    def mark(self, point: int) -> None:
        """Point ``point`` is passed now."""
        self._point.append(point)
        self._ns.append(time.perf_counter_ns())

    def stamps(self) -> np.ndarray:
        """The marks so far, ``(n, 2)`` int64: point index, perf_counter_ns."""
        return np.column_stack([np.asarray(self._point, dtype=np.int64), np.asarray(self._ns, dtype=np.int64)])

    def write(self) -> Path:
        """Write the stamps and the points' names; returns the ``.npy`` path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        stem = self.folder / f"{self.role}-{os.getpid()}"
        np.save(stem.with_suffix(".npy"), self.stamps())
        stem.with_suffix(".json").write_text(json.dumps({"role": self.role, "points": list(self.points)}) + "\n")
        return stem.with_suffix(".npy")
