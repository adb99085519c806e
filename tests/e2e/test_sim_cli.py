"""`python -m ground.sim run/compare` as a user runs it: files, figures, summary consistent with the tlog, and the
processes stopped on Ctrl-C and when one crashes."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ground.launch import find_free_instance
from plumbing.dialect import tlog_reader
from plumbing.methods import METHOD_NAMES
from tools.short_acm import short_acm1

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
FIGURES = ("states.png", "errors.png", "effectors.png", "virtual.png", "limits.png")
MISSED_TOLERANCE = 1e-3  # N, N, N m (ground.attainability.MISSED_TOLERANCE)
SHORT_ACM = short_acm1("acm1_short", duration_s=6.0, start_s=1.0, final="theta_deg = 0.0\ntheta_tol_deg = 10.0\n")


def short_acm(tmp_path: Path) -> Path:
    path = tmp_path / "acm1_short.toml"
    path.write_text(SHORT_ACM)
    return path


def sim(*args: str, timeout_s: float = 400.0, cwd: Path = ROOT, **kwargs: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ground.sim", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout_s, **kwargs)


def processes_of_instance(instance: int) -> list[int]:
    """PIDs of live plant/FCS processes started with --instance N (zombies excluded)."""
    pids = []
    needle = f"--instance\0{instance}\0".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
            state = (entry / "stat").read_text().split()[2]
        except (FileNotFoundError, ProcessLookupError, PermissionError, IndexError):
            continue
        if needle in cmdline + b"\0" and (b"\0sitl\0" in cmdline or b"\0fcs\0" in cmdline) and state != "Z":
            pids.append(int(entry.name))
    return pids


def tlog_facts(path: Path) -> tuple[int, int]:
    """(distinct ACTUATOR_OUTPUT_STATUS steps, max CA_ITER) read with pymavlink alone."""
    conn = tlog_reader(str(path))
    steps = set()
    max_iter = -1
    while True:
        msg = conn.recv_match(type=["ACTUATOR_OUTPUT_STATUS", "NAMED_VALUE_INT"])
        if msg is None:
            break
        if msg.get_type() == "ACTUATOR_OUTPUT_STATUS":
            steps.add(msg.time_usec)
        elif msg.name == "CA_ITER":
            max_iter = max(max_iter, msg.value)
    conn.close()
    return len(steps), max_iter


def tlog_attainability(path: Path) -> tuple[int, int, int, float]:
    """(steps with CA_ATTN, attainable steps, attainable steps with some |TAU_U| axis above the tolerance, smallest
    CA_SCALE) read with pymavlink alone, keyed by FCS time."""
    conn = tlog_reader(str(path))
    attn: dict[int, int] = {}
    unallocated: dict[int, float] = {}
    smallest = float("inf")
    while True:
        msg = conn.recv_match(type=["NAMED_VALUE_INT", "NAMED_VALUE_FLOAT", "DEBUG_VECT"])
        if msg is None:
            break
        if msg.get_type() == "NAMED_VALUE_INT" and msg.name == "CA_ATTN":
            attn.setdefault(round(msg.time_boot_ms / 10), msg.value)
        elif msg.get_type() == "NAMED_VALUE_FLOAT" and msg.name == "CA_SCALE":
            smallest = min(smallest, msg.value)
        elif msg.get_type() == "DEBUG_VECT" and msg.name == "TAU_U":
            unallocated.setdefault(round(msg.time_usec / 10_000), max(abs(msg.x), abs(msg.y), abs(msg.z)))
    conn.close()
    attainable = [k for k, value in attn.items() if value == 1]
    missed = sum(1 for k in attainable if unallocated[k] > MISSED_TOLERANCE)
    return len(attn), len(attainable), missed, smallest


def check_figures(directory: Path, prefix: str = "") -> None:
    for name in FIGURES:
        data = (directory / f"{prefix}{name}").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name


def test_run_writes_everything(tmp_path: Path) -> None:
    """Run from a directory of the user's, outside the repository, with a relative ``--out`` (the plant and the FCS
    run from the repository's root: they get the folder's absolute path)."""
    out = tmp_path / "out"
    result = sim("run", str(short_acm(tmp_path)), "--allocator", "ca1", "--out", "out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "Table 5" in result.stdout and "ca1" in result.stdout
    assert "acm1_short/ca1 [" in result.stderr and "x real time" in result.stderr  # the progress bar
    for name in ("flight.tlog", "truth.npy", "summary.json", "sitl.log", "fcs.log"):
        assert (out / name).is_file(), name
    check_figures(out)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("acm", "method", "tracking_error_si", "constraints_activated", "max_ca_iterations", "violations",
                "moment_priority", "final", "lost_packets", "missing_steps", "run"):
        assert key in summary, key
    assert summary["method"] == "ca1" and summary["acm"] == "acm1_short"
    steps, max_iter = tlog_facts(out / "flight.tlog")
    assert summary["samples"] == steps >= 599
    assert summary["max_ca_iterations"] == max_iter >= 1
    assert summary["run"]["link"]["tlog_records"] > 10 * steps
    assert set(summary["tracking_error_si"]) == {"x", "h", "vx", "vz", "theta", "q"}
    run = summary["run"]  # timed from arm: the launch is launch_to_arm_s alone
    assert 0.0 < run["launch_to_arm_s"] < run["wall_s"] and 0.0 < run["flight_wall_s"] < run["wall_s"]
    assert run["launch_to_arm_s"] + run["flight_wall_s"] <= run["wall_s"]
    assert run["steps"] == round(run["sim_s"] / 0.01) + 1 >= summary["samples"]
    assert abs(run["steps_per_s"] * run["flight_wall_s"] - run["steps"]) <= 0.01 * run["steps"]
    assert run["real_time_factor"] > run["sim_s"] / run["wall_s"]
    # the attainable set, against the tlog's CA_ATTN / TAU_U / CA_SCALE
    with_attn, attainable, missed, smallest = tlog_attainability(out / "flight.tlog")
    record = summary["attainable"]
    assert record["steps"] == with_attn == steps
    assert record["attainable_steps"] == attainable and 0 < attainable < steps  # the climb saturates ca1 for a while
    assert record["steps_fraction"] == pytest.approx(attainable / steps, rel=1e-12)
    assert record["missed_steps"] == missed
    assert 0 <= record["missed_steps_by_linearisation"] <= missed
    assert record["min_scaling"] == pytest.approx(smallest, rel=1e-6) and smallest < 1.0
    assert set(record["max_missed_error"]) == {"f_x_n", "f_z_n", "m_nm"}
    data = (out / "attainable.png").read_bytes()  # the one-step set's slices at the events and the scaling
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_compare_every_method(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    result = sim("compare", str(short_acm(tmp_path)), "--out", str(out), "--no-progress")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["methods"] == list(METHOD_NAMES) and summary["failed"] == {}
    assert set(summary["runs"]) == set(METHOD_NAMES)
    check_figures(out, "compare_")
    for method in METHOD_NAMES:
        run = json.loads((out / method / "summary.json").read_text())
        assert run == summary["runs"][method]  # each run's summary.json, its ``run`` block included
        assert run["violations"]["total"] == 0, (method, run["violations"])
        steps, max_iter = tlog_facts(out / method / "flight.tlog")
        assert run["samples"] == steps and run["max_ca_iterations"] == max_iter
    assert summary["runs"]["pinv"]["max_ca_iterations"] == 0  # no solver in the baseline
    for line in METHOD_NAMES:
        assert f"\n{line} " in result.stdout


def test_ctrl_c_stops_plant_and_fcs(tmp_path: Path) -> None:
    instance = find_free_instance(random.Random())
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "ground.sim", "run", "acm1", "--allocator", "ca2", "--speed", "1",
             "--instance", str(instance), "--out", str(tmp_path / "out"), "--no-figures"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
        )
        try:
            deadline = time.monotonic() + 120.0
            while "x real time" not in err_path.read_text() and time.monotonic() < deadline:
                assert proc.poll() is None, err_path.read_text()
                try:  # waiting on the process doubles as the poll interval (no sleep)
                    proc.wait(timeout=0.1)
                except subprocess.TimeoutExpired:
                    pass
            assert "x real time" in err_path.read_text(), "the run never started"
            assert processes_of_instance(instance), "plant and FCS should be running"
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert code == 130, err_path.read_text()
    assert "interrupted" in err_path.read_text()
    assert processes_of_instance(instance) == []


def test_bad_fcs_config_is_refused_before_any_process(tmp_path: Path) -> None:
    """A bad --fcs-config is judged by the FCS's own reader up front (exit 2), not after the processes start;
    a process crashing during a run is named by tests/ground/test_sim.py."""
    bad = tmp_path / "fcs.toml"
    bad.write_text((ROOT / "configs" / "fcs.toml").read_text().replace("i_max = 10", "i_max = -3"))
    instance = find_free_instance(random.Random())
    result = sim("run", str(short_acm(tmp_path)), "--allocator", "ca2", "--out", str(tmp_path / "o"),
                 "--fcs-config", str(bad), "--instance", str(instance), "--no-progress", timeout_s=120)
    assert result.returncode == 2
    assert result.stderr.strip() == f"error: --fcs-config: {bad}: allocation.i_max: must be >= 1 (got -3)"
    assert processes_of_instance(instance) == [] and not (tmp_path / "o").exists()


def test_adjacent_instances_fly_at_the_same_time(tmp_path: Path) -> None:
    """Instances N and N + 1 share no port (stride 20): two runs flown at once both finish, each on its own
    instance, neither hearing the other (no foreign packet on any link)."""
    from ground.launch import busy_ports

    rng = random.Random()
    for _ in range(50):  # a free pair: other runs on this machine may hold some instances
        first = find_free_instance(rng, low=30, high=490)
        if not busy_ports(first + 1):
            break
    else:
        pytest.skip("no two adjacent free instances on this machine")
    acm = tmp_path / "adjacent.toml"
    acm.write_text(short_acm1("adjacent", duration_s=3.0, start_s=0.5))
    procs = {}
    for n in (first, first + 1):
        with open(tmp_path / f"err{n}.txt", "w") as err:
            procs[n] = subprocess.Popen([sys.executable, "-m", "ground.sim", "run", str(acm), "--allocator", "ca2",
                                         "--speed", "1", "--instance", str(n), "--out", str(tmp_path / f"out{n}"),
                                         "--no-figures", "--no-progress"], cwd=ROOT, stdout=subprocess.DEVNULL,
                                        stderr=err)
    try:
        deadline = time.monotonic() + 120.0
        both_flying = False
        while not both_flying and time.monotonic() < deadline and all(p.poll() is None for p in procs.values()):
            both_flying = all(len(processes_of_instance(n)) == 2 for n in procs)
            if not both_flying:
                try:  # waiting on a run doubles as the poll interval (no sleep)
                    procs[first].wait(timeout=0.05)
                except subprocess.TimeoutExpired:
                    pass
        assert both_flying, "the two runs never flew at the same time"
        codes = {n: p.wait(timeout=300) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)
    for n, code in codes.items():
        assert code == 0, (tmp_path / f"err{n}.txt").read_text()
        summary = json.loads((tmp_path / f"out{n}" / "summary.json").read_text())
        run = summary["run"]
        assert run["instance"] == n and summary["samples"] == 300
        assert run["link"]["foreign_packets"] == 0 and run["link"]["rejected_packets"] == 0
        assert run["fcs_links"]["rejected"] == 0 and run["fcs_links"]["sim_link"]["foreign"] == 0, run["fcs_links"]
