"""The end of the plant's start-up: the long-lived objects frozen out of the garbage collector, the start-up CPU.

:func:`finish` runs once, when the vehicle, the physics with its compiled kernels, the sensors, the truth log and
the link are built, just before the loop's first step (the FCS does the same: fcs/startup.py; the packages never
import one another). Everything alive then lives as long as the process (about 115 000 objects, most of them
numba's typing and code objects). ``gc.freeze()`` moves them all to the interpreter's permanent generation,
which no collection traverses: a full (generation 2) collection of them costs 70-100 ms of CPU on this machine, a
real-time overrun whenever the interpreter decides to run one during the loop; after the freeze it traverses only
what the loop itself keeps (microseconds). There is no collection before the freeze (it would cost that same
70-100 ms once per process, for a few start-up cycles). docs/decisions.md, "Frozen start-up objects".
"""

from __future__ import annotations

import gc
import resource
from dataclasses import dataclass

__all__ = ["StartUp", "finish"]


@dataclass(frozen=True)
class StartUp:
    """What :func:`finish` measured: the process's CPU seconds (user + system) from launch to the end of its
    start-up, and how many objects the collector then froze (``gc.get_freeze_count()``)."""

    cpu_s: float
    frozen_objects: int

    def as_dict(self) -> dict[str, float | int]:
        """The ``start_up`` entry of the ``--stats`` file, written at exit: also how many objects the collector
        tracks then (what a full collection at the end of the run traverses, the frozen ones not counted)."""
        return {"cpu_s": self.cpu_s, "frozen_objects": self.frozen_objects,
                "tracked_objects_at_exit": len(gc.get_objects())}


def finish() -> StartUp:
    """Freeze every object tracked by the garbage collector now (``gc.freeze()``) and read the start-up CPU."""
    gc.freeze()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return StartUp(cpu_s=usage.ru_utime + usage.ru_stime, frozen_objects=gc.get_freeze_count())
