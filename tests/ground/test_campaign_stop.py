"""A local campaign's workers are threads of its process (ground/campaign/execute.py): ``stop_runs`` ends the runs
their tasks wait on, and no run starts after it until ``accept_runs`` (ground/campaign/task.py)."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

import pytest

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


def test_a_signal_while_waiting_on_a_result_stops_the_campaign_and_blames_no_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGINT's Interrupted raised inside ``future.result()`` (the main thread waits there while a run flies) stops
    the campaign; it is not that run's failure: no row is stored for it (a row "failed: Interrupted: SIGINT" made
    --resume fly a finished run again, and tests/e2e/test_campaign.py's resume test flaky under load)."""
    import distributed

    from ground.campaign import execute
    from ground.campaign.plan import plan_runs
    from ground.campaign.spec import load_campaign
    from ground.cli import InterruptFlag, Interrupted

    spec = tmp_path / "c.toml"
    spec.write_text('[campaign]\nname = "s"\nacms = ["climb_step"]\nallocators = ["ca2"]\nseeds = 2\n')
    runs = plan_runs(load_campaign(spec))

    class Future:
        def __init__(self, key: str) -> None:
            self.key = key

        def result(self) -> None:
            raise Interrupted("SIGINT")  # what the handler does when the signal lands in this wait

        def done(self) -> bool:
            return False

    class Client:
        loop = None

        def submit(self, fn: object, task: object, key: str, pure: bool) -> Future:
            return Future(key)

        def cancel(self, futures: list) -> None:
            pass

    class Bar:
        def set_postfix(self, *args: object, **kwargs: object) -> None:
            pass

        def update(self, n: int) -> None:
            pass

    monkeypatch.setattr(distributed, "as_completed", lambda futures, loop=None: iter(futures))
    rows: dict[str, dict[str, object]] = {}
    execute.prepare_run_dirs(runs, tmp_path / "out")
    with pytest.raises(Interrupted):
        execute._fly(Client(), runs, tmp_path / "out", execute.ExecuteOptions(), rows, lambda: None, Bar(),
                     InterruptFlag())
    assert rows == {} and not list((tmp_path / "out" / "runs").glob("*/row.json"))


@pytest.mark.parametrize("dashboard", [False, True])
def test_the_local_cluster_spends_no_cpu_on_profiling_or_fast_ticks(dashboard: bool) -> None:
    """CMP-10: the campaign's own workers neither profile their tasks nor tick every 20 ms, and sample the system
    every 0.5 s only for a dashboard; the settings hold for the cluster's life and are dask's own afterwards."""
    import io

    import dask
    import distributed  # noqa: F401 - dask's config holds distributed's defaults once it is imported

    from ground.campaign import execute

    before = dask.config.get("distributed.admin.tick.interval")
    options = execute.ExecuteOptions(workers=1, dashboard=dashboard)
    with execute.connect(options, io.StringIO()) as client:
        worker = next(iter(client.cluster.workers.values()))
        callbacks = {name: cb.callback_time for name, cb in worker.periodic_callbacks.items()}
        assert "profile" not in callbacks and "profile-cycle" not in callbacks, callbacks
        assert callbacks["tick"] == 1000 and callbacks["memory_monitor"] == 1000, callbacks
        assert callbacks["monitor"] == (500 if dashboard else 5000), callbacks
    assert dask.config.get("distributed.admin.tick.interval") == before
