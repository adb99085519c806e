"""The end of a process's start-up (the FCS's and the plant's): the long-lived objects frozen out of the garbage
collector, the start-up CPU.

:func:`finish` runs once, just before the loop's first step: in the FCS when the configuration, the control code,
the allocator with its compiled kernels and both links are built; in the plant when the vehicle, the physics with its
compiled kernels, the sensors, the truth log and the link are. Everything alive then lives as long as the process
(about 175 000 objects, most of them numba's typing and code objects). ``gc.freeze()`` moves them all to the
interpreter's permanent generation, which no collection traverses: a full (generation 2) collection of them costs
several control periods of CPU (docs/performance.md, "Start-up"), a real-time overrun whenever one runs in the loop;
after the freeze it traverses only what the loop itself keeps (microseconds).

Nor does the collector run during the start-up: :func:`paused` (``python -m fcs``, ``vtol-fcs`` and ``python -m
sitl`` from their first line, before the heavy imports; ``vtol-sitl`` once its module is imported) disables it and
:func:`finish` enables it again after the freeze. The start-up makes its objects to keep them: with the collector
running it examined them again and again (about 270 collections, two of them full; their CPU: docs/performance.md,
"Start-up") and found almost nothing to free (about 1 100 objects in cycles, now frozen with the rest).
docs/decisions/fcs-loop.md FCS-21.
"""

from __future__ import annotations

import contextlib
import gc
import resource
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["StartUp", "finish", "paused"]


@dataclass(frozen=True)
class StartUp:
    """What :func:`finish` measured: the process's CPU seconds (user + system) from launch to the end of its
    start-up, how many objects the collector then froze (all it tracked; in a child of a warm start server, the
    ones made since the server's own freeze), and how many collections (all generations) ran since :func:`paused`
    was entered (since the process started when it was not)."""

    cpu_s: float
    frozen_objects: int
    collections: int

    def as_dict(self) -> dict[str, float | int]:
        """The ``start_up`` entry of the ``--stats`` file, written at exit: also how many objects the collector
        tracks then (what a full collection at the end of the run traverses, the frozen ones not counted) and the
        process's CPU seconds so far (``cpu_at_exit_s``: the start-up's, the loop's and its end's)."""
        return {"cpu_s": self.cpu_s, "frozen_objects": self.frozen_objects, "collections": self.collections,
                "tracked_objects_at_exit": len(gc.get_objects()), "cpu_at_exit_s": _process_cpu_s()}


_collections_before = 0  # collections run when paused() was last entered
_enabled_before = True  # the collector's state when the outermost paused() was entered (on, when it never was)
_depth = 0  # paused() blocks entered and not yet left


def _collections() -> int:
    return sum(generation["collections"] for generation in gc.get_stats())


@contextlib.contextmanager
def paused() -> Iterator[None]:
    """No cyclic garbage collection until :func:`finish` (``gc.disable()``); on leaving, the collector is enabled
    again if it was when entered (a start-up that failed, or a command line run inside another program). Nested
    pauses (``python -m sitl`` pauses, then ``sitl.cli.main`` does) are one: the outermost's state counts, so the
    :func:`finish` inside them enables the collector (an inner pause saw it off and kept the plant's loop without
    it)."""
    global _collections_before, _enabled_before, _depth
    outermost = _depth == 0
    enabled = gc.isenabled()
    if outermost:
        _enabled_before = enabled
        gc.disable()
        _collections_before = _collections()
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if outermost:
            _enabled_before = True  # a finish() outside a pause enables the collector
            if enabled:
                gc.enable()


def finish() -> StartUp:
    """Freeze every object tracked by the garbage collector now (``gc.freeze()``), enable the collector for the loop
    (paused by :func:`paused` during the start-up; left off when it was off before :func:`paused`, as in a host
    program that runs without it) and read the start-up CPU. The freeze is not undone: it is meant to happen once
    per process (a command line run inside another program leaves that program's objects of the moment frozen)."""
    collections = _collections() - _collections_before
    # What the freeze moves, counted before it: gc.get_freeze_count() walks the whole permanent generation, a warm
    # start server's ~130 000 objects in a child forked from it (6-9 ms of cache misses), to count them.
    frozen = len(gc.get_objects(0)) + len(gc.get_objects(1)) + len(gc.get_objects(2))  # one list at a time
    gc.freeze()
    if _enabled_before:
        gc.enable()
    return StartUp(cpu_s=_process_cpu_s(), frozen_objects=frozen, collections=collections)


def _process_cpu_s() -> float:
    """This process's user + system CPU seconds so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
