"""The recorded tlog, read with pymavlink alone (mavutil.mavlink_connection on the file) and counted by code
independent of ground.analysis, gives the same violation counts, maximum CA iterations and constraint
activations as summary.json."""

from __future__ import annotations

import io
import json
import math
import tomllib
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from ground.acm_file import load_acm
from ground.launch import SimSettings
from plumbing.dialect import tlog_reader
from ground.runs import run_one
from tools.short_acm import short_acm1

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "vehicles" / "paper.toml"
# ACM 1's climb and pitch-up, compressed: the thrusts saturate and the tilts hit their rate limits.
SHORT_ACM = short_acm1("acm1_climb", duration_s=8.0, start_s=1.0)


def limits() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    doc = tomllib.loads(PAPER.read_text())
    th = doc["thruster"]
    lo = [t["thrust_min_n"] for t in th] + [math.radians(t["tilt_min_deg"]) for t in th]
    hi = [t["thrust_max_n"] for t in th] + [math.radians(t["tilt_max_deg"]) for t in th]
    rate = [t["thrust_rate_limit_n_per_s"] for t in th] + [math.radians(t["tilt_rate_limit_deg_per_s"]) for t in th]
    return np.array(lo), np.array(hi), np.array(rate)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("tlog_run")
    acm_path = tmp / "acm1_climb.toml"
    acm_path.write_text(SHORT_ACM)
    run_one(load_acm(acm_path), "ca3", tmp / "out", settings=SimSettings(progress=False), figures=False,
            stderr=io.StringIO())
    return tmp / "out"


def test_pymavlink_counts_match_the_summary(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    conn = tlog_reader(str(run_dir / "flight.tlog"))
    commands: dict[int, list[float]] = {}
    named: dict[str, dict[int, int]] = {"CA_ITER": {}, "CA_WSET": {}, "CA_WRATE": {}}
    while True:
        msg = conn.recv_match(type=["ACTUATOR_OUTPUT_STATUS", "NAMED_VALUE_INT"])
        if msg is None:
            break
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "ACTUATOR_OUTPUT_STATUS":
            commands.setdefault(msg.time_usec // 10_000, list(msg.actuator[:4]))
        elif msg.name in named:
            named[msg.name].setdefault(msg.time_boot_ms // 10, msg.value)
    conn.close()

    lo, hi, rate = limits()
    # Tolerance: two float32 roundings of the actuator's range (documented in ground/metrics.py).
    eps32 = float(np.finfo(np.float32).eps)
    tol = [2 * max(float(np.spacing(np.float32(max(abs(a), abs(b))))), eps32 * (b - a) / 2) + 1e-9
           for a, b in zip(lo, hi)]
    position = rate_count = 0
    previous: tuple[int, list[float]] | None = None
    for k in sorted(commands):
        u = commands[k]
        for i in range(4):
            if u[i] < lo[i] - tol[i] or u[i] > hi[i] + tol[i]:
                position += 1
            if previous is not None and abs(u[i] - previous[1][i]) > rate[i] * 0.01 * (k - previous[0]) + tol[i]:
                rate_count += 1
        previous = (k, u)
    tlog_viol = summary["violations"]["tlog_commands"]
    assert (position, rate_count) == (tlog_viol["position"], tlog_viol["rate"])
    assert max(named["CA_ITER"].values()) == summary["max_ca_iterations"]
    assert len(commands) == summary["samples"]

    # Constraint activations from CA_WSET / CA_WRATE: 2 bits per actuator (01 upper, 10 lower), rate bit i.
    names = ["T_canard", "T_wing", "Gamma_canard", "Gamma_wing"]
    counted: Counter[str] = Counter()
    for k, wset in named["CA_WSET"].items():
        if k not in commands:
            continue
        wrate = named["CA_WRATE"][k] if k in named["CA_WRATE"] else 0
        for i in range(4):
            bits = (wset >> (2 * i)) & 0b11
            if bits:
                side = "max" if bits == 0b01 else "min"
                counted[f"{names[i]} {side}" + (" rate" if (wrate >> i) & 1 else "")] += 1
    reported = {c["label"]: c["samples"] for c in summary["constraints_activated"]}
    assert dict(counted) == reported
    assert reported, "the climb saturates the allocator"
