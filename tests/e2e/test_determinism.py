"""Reproducible runs: the same ACM flown twice in lockstep at two speed factors (max and 2) gives bit-identical
actuator command sequences, both as the plant applied them (truth log) and as the FCS reported them (tlog).
The timeline is uploaded before arming and every setpoint carries its effect time, so wall-clock pacing cannot
leak into the simulation."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from ground.acm import load_acm
from ground.mav import tlog_reader
from ground.sim import SimSettings, fly
from tests.e2e.short_acm import short_acm1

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


def test_two_speeds_identical_commands(tmp_path: Path) -> None:
    acm_path = tmp_path / "short.toml"
    acm_path.write_text(SHORT_ACM)
    acm = load_acm(acm_path)
    records = []
    for speed in ("max", "2.0"):
        records.append(fly(acm, "ca2", tmp_path / f"speed_{speed}", settings=SimSettings(speed=speed, progress=False),
                           stderr=io.StringIO()))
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
