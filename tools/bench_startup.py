"""Start-up benchmark: CPU seconds from launch to ready of the FCS and the plant, and ``vtol-sim run``'s launch to arm.

Run from the repository root::

    python tools/bench_startup.py                  # warm numba cache, 5 starts of each
    python tools/bench_startup.py --cold 1         # also starts with an empty numba cache (NUMBA_CACHE_DIR)
    python tools/bench_startup.py --sim 5          # also 5 runs of vtol-sim on a 0.5 s hover ACM

"Ready" is the line each process logs when its loop is about to start (the FCS: ``vehicle ..., allocator ...``
after its configuration, control code, kernels and links are up; the plant: ``plant ... on ...``). At that
moment the process's user + system CPU is read from ``/proc/PID/stat``; the process is then stopped (SIGTERM).
Each process runs alone, lockstep, on a free instance, with nothing to talk to: what is measured is the start-up
only. ``--cold N``: N more starts of each with ``NUMBA_CACHE_DIR`` an empty directory (every kernel compiled).

``--sim N``: ``python -m ground.sim run`` of a 0.5 s hover, ca2 (``tools/short_acm.py``), no figures; reports its
"launch to arm" (wall), its whole wall time (start to exit), what of it came after the flight (the wall time less
the launch to arm and the flight from arm to the last step, both from its log line: stopping the FCS and the plant,
the analysis, the exits; docs/decisions/timing.md TIM-9..TIM-12), the CPU of the whole run (vtol-sim and every
process it started, from ``RUSAGE_CHILDREN``), and vtol-sim's own CPU (read from ``/proc`` as it exits). Run it in
two checkouts, interleaved, for a before/after.

The peer, in the same run: ``python -c "import numpy"`` (the floor of any process here); every figure is also
printed as a multiple of the peer's median. Medians throughout; CPU seconds, not wall clock, since the machine is
shared.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
READY = {"fcs": re.compile(rb"fcs INFO: vehicle .*, allocator "), "sitl": re.compile(rb"sitl.cli INFO: plant ")}
READY_TIMEOUT_S = 600.0  # a cold numba cache compiles every kernel (tens of seconds on a loaded machine)
SIM_TIMEOUT_S = 300.0  # one 0.5 s hover run, launch included


def _env(cache_dir: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return env


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * TICK_S


def _free_instance() -> int:
    sys.path.insert(0, str(REPO))
    from ground.launch import find_free_instance
    from plumbing.ports import MAX_INSTANCE

    return find_free_instance(low=2000, high=MAX_INSTANCE)  # above vtol-sim's range (docs/decisions/ground.md GND-26)


def _stop(proc: subprocess.Popen, signum: int) -> None:
    """Stop ``proc`` with ``signum``; SIGKILL after 30 s."""
    proc.send_signal(signum)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def start_to_ready(role: str, cache_dir: Path | None) -> float:
    """CPU seconds of one ``python -m ROLE`` process from launch to its ready line (then it is stopped)."""
    argv = [sys.executable, "-m", role, "--instance", str(_free_instance()), "--log-level", "info"]
    proc = subprocess.Popen(argv, cwd=REPO, env=_env(cache_dir), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        seen = b""
        fd = proc.stderr.fileno()
        while True:  # the log read as it comes (select: a silent, stuck process still meets the deadline)
            readable, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(fd, 65536) if readable else b""
            if not chunk:  # the deadline passed, or the process closed its stderr (it ended)
                break
            seen += chunk
            if READY[role].search(seen):
                return _cpu_s(proc.pid)
        raise RuntimeError(f"{role} did not get ready (exit {proc.poll()}):\n{seen.decode(errors='replace')[-2000:]}")
    finally:
        _stop(proc, signal.SIGTERM)
        proc.stderr.close()


def peer() -> float:
    """CPU seconds of ``python -c "import numpy"`` (children's rusage around it)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", "import numpy"], check=True, env=_env(None))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def sim_run(work: Path, acm: Path) -> tuple[float, float, float, float, float]:
    """One ``vtol-sim run`` of ``acm``: (launch to arm wall s, CPU s of the whole run, vtol-sim's own CPU s, its wall
    s from start to exit, the wall s of it after the flight)."""
    out = work / "run"
    argv = [sys.executable, "-m", "ground.sim", "run", str(acm), "--allocator", "ca2", "--no-figures",
            "--no-progress", "--out", str(out), "--log-level", "info"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryFile() as log:  # a file, not a pipe: a chatty run can never block on a full pipe
        started_s = time.monotonic()
        proc = subprocess.Popen(argv, cwd=REPO, env=_env(None), stdout=log, stderr=subprocess.STDOUT)
        own = 0.0
        try:
            deadline = time.monotonic() + SIM_TIMEOUT_S
            while proc.poll() is None:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"vtol-sim run did not end within {SIM_TIMEOUT_S:.0f} s")
                try:
                    own = _cpu_s(proc.pid)
                except (OSError, IndexError):
                    pass
                time.sleep(0.002)  # polling the CPU counter of a running process (a benchmark, not a test)
            wall_s = time.monotonic() - started_s
        finally:
            if proc.poll() is None:  # an error or Ctrl-C here: vtol-sim stops the plant and the FCS it started
                _stop(proc, signal.SIGINT)
        log.seek(0)
        text = log.read().decode(errors="replace")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    m = re.search(r"launch to arm ([0-9.]+) s; \d+ steps in ([0-9.]+) s from arm", text)
    if proc.returncode != 0 or m is None:
        raise RuntimeError(f"vtol-sim run failed ({proc.returncode}):\n{text[-2000:]}")
    arm_s, flight_s = float(m.group(1)), float(m.group(2))
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return arm_s, cpu_s, own, wall_s, wall_s - arm_s - flight_s


def _line(name: str, values: list[float], floor: float) -> str:
    med = statistics.median(values)
    return (f"{name:<34} median {med:6.2f} s  ({med / floor:5.1f} x peer)  "
            f"[{', '.join(f'{v:.2f}' for v in values)}]")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=5, help="warm-cache starts of each process")
    parser.add_argument("--cold", type=int, default=0, help="starts of each with an empty numba cache")
    parser.add_argument("--sim", type=int, default=0, help="vtol-sim runs of a 0.5 s hover")
    parser.add_argument("--roles", default="fcs,sitl", help="which processes (comma-separated: fcs, sitl)")
    args = parser.parse_args(argv)
    roles = [r for r in args.roles.split(",") if r]
    results: dict[str, list[float]] = {"peer (python -c 'import numpy')": []}
    for role in roles:
        start_to_ready(role, None)  # the cache is filled (and the files are in the page cache) before measuring
    for _ in range(args.repeat):
        results["peer (python -c 'import numpy')"].append(peer())
        for role in roles:
            results.setdefault(f"{role} CPU to ready, warm cache", []).append(start_to_ready(role, None))
    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        work = Path(tmp)
        for i in range(args.cold):
            for role in roles:
                cache = work / f"numba-{role}-{i}"
                cache.mkdir()
                results.setdefault(f"{role} CPU to ready, cold cache", []).append(start_to_ready(role, cache))
        if args.sim:
            sys.path.insert(0, str(REPO / "tools"))
            from short_acm import hover_acm

            acm = work / "hover.toml"
            acm.write_text(hover_acm("hover", duration_s=0.5))
            for _ in range(args.sim):
                arm_s, cpu_s, own_s, wall_s, after_s = sim_run(work, acm)
                results.setdefault("vtol-sim run: launch to arm (wall)", []).append(arm_s)
                results.setdefault("vtol-sim run: start to exit (wall)", []).append(wall_s)
                results.setdefault("vtol-sim run: after the flight (wall)", []).append(after_s)
                results.setdefault("vtol-sim run: CPU, all processes", []).append(cpu_s)
                results.setdefault("vtol-sim run: CPU, vtol-sim itself", []).append(own_s)
    floor = statistics.median(results["peer (python -c 'import numpy')"])
    for name, values in results.items():
        print(_line(name, values, floor))
    return 0


if __name__ == "__main__":
    sys.exit(main())
