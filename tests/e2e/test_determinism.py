"""Reproducible runs: the same ACM flown twice in lockstep at two speed factors (max and 2) gives bit-identical
actuator command sequences, both as the plant applied them (truth log) and as the FCS reported them (tlog).
The timeline is uploaded before arming and every setpoint carries its effect time, so wall-clock pacing cannot
leak into the simulation."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from ground.acm import Acm
from ground.acm_file import load_acm
from ground.flight import FlightRecord, fly
from ground.launch import SimSettings
from plumbing.dialect import tlog_reader
from tools.short_acm import short_acm1

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]


# The first 8 s of ACM 1 (climb at 4 m/s and pitch-up from t = 2 s): thrust saturates, the allocator works.
SHORT_ACM = short_acm1("acm1_short", duration_s=8.0, start_s=2.0)


def commands_from_tlog(path: Path) -> np.ndarray:
    """(K, 4) ACTUATOR_OUTPUT_STATUS actuator values in time order, with pymavlink alone."""
    conn = tlog_reader(str(path))
    seen: dict[int, list[float]] = {}
    while True:
        msg = conn.recv_match(type="ACTUATOR_OUTPUT_STATUS")
        if msg is None:
            break
        seen.setdefault(msg.time_usec, list(msg.actuator[:4]))
    conn.close()
    return np.array([seen[t] for t in sorted(seen)])


@pytest.fixture(scope="module")
def short_acm(tmp_path_factory: pytest.TempPathFactory) -> Acm:
    acm_path = tmp_path_factory.mktemp("acm") / "short.toml"
    acm_path.write_text(SHORT_ACM)
    return load_acm(acm_path)


@pytest.fixture(scope="module")
def lossless(short_acm: Acm, tmp_path_factory: pytest.TempPathFactory) -> FlightRecord:
    """The short ACM at maximum speed, no loss (shared by the tests below)."""
    return fly(short_acm, "ca2", tmp_path_factory.mktemp("speed_max"), settings=SimSettings(progress=False),
               stderr=io.StringIO())


def test_two_speeds_identical_commands(short_acm: Acm, lossless: FlightRecord, tmp_path: Path) -> None:
    acm = short_acm
    records = [lossless, fly(acm, "ca2", tmp_path / "speed_2", settings=SimSettings(speed="2.0", progress=False),
                             stderr=io.StringIO())]
    truths = [np.load(r.truth) for r in records]
    a, b = (t["actuator_command"] for t in truths)
    assert a.shape == b.shape and a.shape[0] >= 799
    assert np.array_equal(a, b), f"first difference at row {np.argmax(np.any(a != b, axis=1))}"
    assert np.array_equal(truths[0]["state"], truths[1]["state"])
    # The commands moved (a constant sequence would compare equal trivially).
    assert np.ptp(a[:, 0]) > 0.5
    ca, cb = (commands_from_tlog(r.tlog) for r in records)
    assert ca.shape == cb.shape and ca.shape[0] == a.shape[0]
    assert np.array_equal(ca, cb)
    # For the record (not asserted: no wall-clock asserts): the real-time factors of the two runs.
    print(f"\nreal-time factors: max {records[0].sim_s / records[0].wall_s:.1f}x, "
          f"paced {records[1].sim_s / records[1].wall_s:.1f}x")


def test_twenty_percent_sim_link_loss_flies_the_same_commands(short_acm: Acm, lossless: FlightRecord,
                                                              tmp_path: Path) -> None:
    """Lockstep under 20 % loss each way: re-sends fill every gap, so the flight is the lossless one, bit for bit;
    the losses are counted by the plant (re-sends) and seen by the FCS (lost frames, SYS_STATUS drop_rate_comm)."""
    lossy = fly(short_acm, "ca2", tmp_path / "loss20", settings=SimSettings(progress=False, sim_loss=0.2, loss_seed=3),
                stderr=io.StringIO())
    a, b = (np.load(r.truth) for r in (lossless, lossy))
    assert a["actuator_command"].shape == b["actuator_command"].shape
    assert np.array_equal(a["actuator_command"], b["actuator_command"])
    assert np.array_equal(a["state"], b["state"])
    plant = lossy.process_links["sitl"]["sim_link"]
    fcs = lossy.process_links["fcs"]["sim_link"]
    steps = plant["steps"]
    assert steps == a["actuator_command"].shape[0]
    # about 20 % of the datagrams each way were dropped, and each loss cost a re-send
    assert 0.1 * steps < plant["loss_dropped_out"] < 0.3 * (steps + plant["resends"])
    assert 0.1 * steps < plant["loss_dropped_in"] < 0.3 * (steps + plant["resends"])
    assert plant["resends"] >= plant["loss_dropped_out"] + plant["loss_dropped_in"] - 5
    assert fcs["lost_frames"] >= plant["loss_dropped_out"]  # sequence gaps seen by the FCS
    assert fcs["duplicates"] >= 0.5 * plant["loss_dropped_in"]  # lost answers: the state came again
    assert fcs["drop_rate_comm"] > 1000  # > 10 % in SYS_STATUS units (1/10 000)
    clean = lossless.process_links["sitl"]["sim_link"]
    assert clean["loss_dropped_out"] == clean["loss_dropped_in"] == 0


def test_both_processes_froze_their_start_up_before_the_loop(lossless: FlightRecord) -> None:
    """plumbing/startup.py: no collection ran during either process's start-up, and when its loop starts
    each has frozen everything alive (its configuration, code and loaded kernels) out of the garbage collector's
    reach, so a full collection during the flight traverses only what the loop keeps: at the end of the flight a
    small fraction of the frozen objects."""
    for name in ("fcs", "sitl"):
        started = lossless.process_links[name]["start_up"]
        assert started["cpu_s"] > 0.0 and started["collections"] == 0, (name, started)
        assert 0 < started["tracked_objects_at_exit"] * 20 < started["frozen_objects"], (name, started)
        assert started["cpu_at_exit_s"] > started["cpu_s"], (name, started)  # the flight's CPU on top


def test_two_speeds_identical_commands_on_the_interpreted_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same promise with every kernel interpreted (VTOL_NO_NUMBA=1 in both processes): bit-identical commands and
    states at two speeds. (The interpreted path is not the compiled one's bits: the two agree within tolerances,
    tests/fcs/allocation/test_kernels.py and tests/sitl/test_step_kernel.py.)"""
    monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    acm_path = tmp_path / "short_interpreted.toml"
    acm_path.write_text(short_acm1("acm1_short_interpreted", duration_s=4.0, start_s=1.0))
    acm = load_acm(acm_path)
    records = [fly(acm, "ca2", tmp_path / f"speed_{speed}", settings=SimSettings(speed=speed, progress=False),
                   stderr=io.StringIO()) for speed in ("max", "2.0")]
    a, b = (np.load(r.truth) for r in records)
    assert a["actuator_command"].shape == b["actuator_command"].shape and a["actuator_command"].shape[0] >= 399
    assert np.array_equal(a["actuator_command"], b["actuator_command"])
    assert np.array_equal(a["state"], b["state"])
    assert np.ptp(a["actuator_command"][:, 0]) > 0.5  # the commands moved
