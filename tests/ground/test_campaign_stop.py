"""A local campaign's workers are threads of its process (ground/campaign/execute.py): ``stop_runs`` ends the runs
their tasks wait on, and no run starts after it until ``accept_runs`` (ground/campaign/task.py)."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from ground.campaign import task

SLEEPER = [sys.executable, "-c", "import signal; signal.pause()"]  # a run that ends only when signalled


def test_stop_runs_ends_the_running_runs_and_refuses_new_ones(tmp_path: Path) -> None:
    task.accept_runs()
    results: list[tuple[int | None, bool]] = []
    runner = threading.Thread(target=lambda: results.append(task._run(SLEEPER, tmp_path / "a.log", 60.0)))
    start = time.monotonic()
    runner.start()
    try:
        while not task._runs:
            assert time.monotonic() - start < 30.0 and runner.is_alive(), "the run did not start"
            runner.join(timeout=0.01)  # a short wait on the runner, which never ends before stop_runs
        task.stop_runs()
        runner.join(timeout=30.0)
        assert not runner.is_alive() and results == [(-signal.SIGTERM, False)]  # stopped, not timed out
        assert not task._runs
        assert task._run(SLEEPER, tmp_path / "b.log", 60.0) == (None, False)  # refused: nothing started
        assert not (tmp_path / "b.log").exists()
    finally:
        task.stop_runs()
        runner.join(timeout=30.0)
        task.accept_runs()
    assert task._run([sys.executable, "-c", "raise SystemExit(5)"], tmp_path / "c.log", 60.0) == (5, False)
