"""Ground telemetry of the allocation: CA_WSET / CA_WRATE for every method, CA_WSETC (CA1's cartesian working set)."""

from __future__ import annotations

import dataclasses

from pathlib import Path

import numpy as np
import pytest

from fcs.allocation import make_allocator
from fcs.config import load_fcs, load_vehicle
from fcs.mav import mavlink2
from fcs.telemetry import StepRecord, TelemetryEncoder, TelemetryRates, pack_level_iterations, pack_working_set

ROOT = Path(__file__).resolve().parents[2]
FCS = load_fcs(ROOT / "configs" / "fcs.toml")


def _named_ints(method: str, vehicle_file: str, demand: list[float], settings: object = FCS) -> tuple[dict[str, int], object]:
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / vehicle_file)
    allocator = make_allocator(method, vehicle, settings)
    allocator.reset(vehicle.hover_trim())
    for _ in range(100):
        result = allocator.allocate(np.array(demand))
    record = StepRecord(t_s=1.0, state_time_usec=1_000_000, state=None, control=None, allocation=result,
                        command_u=result.u, armed=True, mode=0, faults=0)
    encoder = TelemetryEncoder(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), vehicle.u_min, vehicle.u_max)
    messages = encoder.step(record, TelemetryRates(), 0, 0)
    named = {m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00"): m.value
             for m in messages if m.get_type() == "NAMED_VALUE_INT"}
    return named, result


@pytest.mark.parametrize("vehicle_file", ["paper.toml", "six_fan.toml"])
def test_ca1_sends_its_cartesian_working_set_as_ca_wsetc(vehicle_file: str) -> None:
    demand = [0.0, -13.0, 0.0] if vehicle_file == "paper.toml" else [0.0, -23.0, 0.0]  # beyond the thrust
    named, result = _named_ints("ca1", vehicle_file, demand)
    n = result.u.size // 2
    w = np.asarray(result.solver_working_set)
    assert result.solver_space == "cartesian"
    assert np.all(w[n:] == 1)  # every Tz on its upper box bound: the paper's T_z,f / T_z,r max (Table 5, ACM 1)
    expected = sum((0b01 if v > 0 else 0b10) << (2 * i) for i, v in enumerate(w) if v != 0)
    assert named["CA_WSETC"] == expected == pack_working_set(w, np.zeros_like(w))[0]
    assert named["CA_WSET"] == pack_working_set(result.position_bound, result.rate_bound)[0]


@pytest.mark.parametrize("method", ["pinv", "ca2", "ca3"])
def test_other_methods_send_no_ca_wsetc(method: str) -> None:
    named, result = _named_ints(method, "paper.toml", [0.0, -13.0, 0.0])
    assert "CA_WSETC" not in named
    assert {"CA_ITER", "CA_WSET", "CA_WRATE", "CA_CONV", "FAULTS"} <= set(named)
    assert result.solver_space == ("none" if method == "pinv" else "actuator")


@pytest.mark.parametrize("method", ["ca1", "ca2", "ca3"])
def test_strict_priority_sends_the_iterations_per_level(method: str) -> None:
    strict = dataclasses.replace(FCS, allocation=dataclasses.replace(FCS.allocation, priority="strict"))
    named, result = _named_ints(method, "paper.toml", [1.0, -13.0, 0.3], strict)
    levels = result.level_iterations
    assert len(levels) == 3 and sum(levels) == result.iterations == named["CA_ITER"]
    assert named["CA_ITERL"] == levels[0] | levels[1] << 8 | levels[2] << 16 == pack_level_iterations(levels)
    weighted, _ = _named_ints(method, "paper.toml", [1.0, -13.0, 0.3])
    assert "CA_ITERL" not in weighted
