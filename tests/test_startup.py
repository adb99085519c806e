"""The end of the FCS's and the plant's start-up (plumbing/startup.py): every object alive then is frozen out of the
collector's reach, what the loop makes afterwards is still collected, and the start-up CPU is the process's own."""

from __future__ import annotations

import gc
import subprocess
import sys
import time
import weakref
from collections.abc import Iterator

import pytest

from plumbing import startup
from tests.paths import REPO


class _Node:
    """A container the collector tracks (and can put in a reference cycle)."""

    def __init__(self) -> None:
        self.other: _Node | None = None


@pytest.fixture
def frozen_world() -> Iterator[None]:
    """Nothing frozen before (an in-process command line test may have reached finish() in this worker) and the
    objects unfrozen, the collector enabled, afterwards: finish() is meant to run once per process."""
    gc.unfreeze()
    assert gc.isenabled()
    try:
        yield
    finally:
        gc.unfreeze()
        gc.enable()


def test_finish_freezes_what_lives_then_and_the_loops_cycles_are_still_collected(frozen_world: None) -> None:
    long_lived = [_Node() for _ in range(2000)]  # stands for the configuration or the vehicle, the kernels
    # The earlier tests' garbage collected now, and no collection until the freeze (as in the paused start-up):
    # a collection in between would free some of what was counted (seen in the full suite: 9 fewer frozen)
    gc.collect()
    gc.disable()
    tracked_before = len(gc.get_objects())
    started = startup.finish()
    assert gc.isenabled()
    # Everything tracked then is frozen, every long-lived one among them; the count within 1 % of the one just
    # before and of the freeze's own (another thread of this process, a pytest-xdist worker's channel, may free or
    # make a few objects in between: the exact count is held in a process of one thread, the test below)
    assert started.frozen_objects >= len(long_lived) and gc.get_freeze_count() >= len(long_lived)
    assert abs(started.frozen_objects - tracked_before) <= tracked_before // 100
    assert abs(started.frozen_objects - gc.get_freeze_count()) <= tracked_before // 100
    # A full collection now traverses none of them: the collector's generations hold only what came after.
    reachable = {id(o) for o in gc.get_objects()}
    assert not any(id(node) in reachable for node in long_lived)
    # A reference cycle made by the loop is still found and freed by a full collection.
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    gone = weakref.ref(a)
    del a, b
    gc.collect()
    assert gone() is None
    # The start-up CPU is this process's user + system time up to the freeze.
    assert 0.0 < started.cpu_s <= time.process_time() + 0.02  # rusage and process_time tick differently
    report = started.as_dict()
    assert report["frozen_objects"] == started.frozen_objects and report["cpu_s"] == started.cpu_s
    assert started.cpu_s <= report["cpu_at_exit_s"] <= time.process_time() + 0.02  # the whole run's, so far
    # At exit the collector tracks only the few objects made since the freeze (this test's), not the start-up's.
    assert 0 < report["tracked_objects_at_exit"] < started.frozen_objects / 100


def test_the_frozen_count_is_the_freezes_own_in_a_process_of_one_thread() -> None:
    """finish() counts what it freezes before the freeze (the count after walks a warm start server's whole permanent
    generation): with no other thread to make or free objects in between, it is gc.get_freeze_count() exactly, and
    exactly what was tracked just before."""

    script = (
        "import gc\n"
        "from plumbing import startup\n"
        "keep = [[k] for k in range(5000)]\n"
        "gc.collect(); gc.disable()\n"
        "tracked = len(gc.get_objects())\n"
        "started = startup.finish()\n"
        "print(started.frozen_objects, gc.get_freeze_count(), tracked)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    frozen, freeze_count, tracked = map(int, done.stdout.split())
    assert frozen == freeze_count == tracked >= 5000


def test_no_collection_runs_while_the_start_up_is_paused_and_the_loop_has_the_collector(frozen_world: None) -> None:
    before = sum(g["collections"] for g in gc.get_stats())
    with startup.paused():
        assert not gc.isenabled()
        garbage = []
        for _ in range(20 * gc.get_threshold()[0]):  # enough allocations for many young collections
            a, b = _Node(), _Node()
            a.other, b.other = b, a
            garbage.append(weakref.ref(a))
            del a, b
        assert sum(g["collections"] for g in gc.get_stats()) == before
        assert all(ref() is not None for ref in garbage)  # nothing collected them
        started = startup.finish()
        assert gc.isenabled() and started.collections == 0 and started.as_dict()["collections"] == 0
    assert gc.isenabled()


def test_a_failed_start_up_leaves_the_collector_as_it_was(frozen_world: None) -> None:
    with pytest.raises(RuntimeError, match="bad config"):
        with startup.paused():
            raise RuntimeError("bad config")
    assert gc.isenabled()
    gc.disable()  # a host program that runs without the collector keeps it off, also through a whole start-up
    with startup.paused():
        pass
    assert not gc.isenabled()
    with startup.paused():
        startup.finish()
        assert not gc.isenabled()
    assert not gc.isenabled()
    startup.finish()  # outside any pause (that one has ended): the collector is enabled for the loop
    assert gc.isenabled()


def test_nested_pauses_are_one_and_the_loop_has_the_collector(frozen_world: None) -> None:
    """python -m sitl pauses the collector, then sitl.cli.main pauses it again: the finish() inside both enables it
    for the loop (the inner pause used to see it off and keep it off), and leaving them keeps it on."""
    with startup.paused():
        with startup.paused():
            assert not gc.isenabled()
            started = startup.finish()
            assert gc.isenabled()
        assert gc.isenabled()
    assert gc.isenabled() and started.collections == 0
