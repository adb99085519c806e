"""fcs/detection_kernel.py: the compiled and the interpreted detection kernels give the same detector, bit for bit,
through declarations, probes, clearings, saturations and unusable readings."""

from __future__ import annotations

import numpy as np
import pytest

from fcs import detection_kernel
from fcs.config import load_vehicle
from fcs.detection import FailureDetector
from plumbing import compiled
from tests.paths import REPO

VEHICLES = [REPO / "configs" / "vehicles" / "paper.toml", REPO / "configs" / "vehicles" / "six_fan.toml"]


def _fly(vehicle, seed: int, steps: int = 2500) -> list[tuple]:
    """A random flight of readings against a detector: commands walking inside the limits (saturating on
    purpose), a first-order plant, one actuator stuck or off for a while, a few NaN readings. Returns everything
    the detector says and holds, step by step."""
    rng = np.random.default_rng(seed)
    detector = FailureDetector(vehicle, 0.01)
    m, n = 2 * vehicle.n_thrusters, vehicle.n_thrusters
    span = vehicle.u_max - vehicle.u_min
    u = vehicle.hover_trim().copy()
    position = u.copy()
    failed = int(rng.integers(0, m))
    held = None
    out = []
    for k in range(steps):
        u = np.clip(u + rng.normal(0.0, 0.05 if k % 300 < 150 else 0.01, m) * span, vehicle.u_min, vehicle.u_max)
        position = position + 0.3 * (u - position)
        reading = position.copy()
        if 400 <= k < 1400:
            held = reading[failed] if held is None else held
            reading[failed] = vehicle.u_min[failed] if failed < n else held
        if k % 397 == 5:
            reading[int(rng.integers(0, m))] = np.nan
        t_s = 0.01 * k
        events = detector.observe(reading, t_s, armed=k > 20)
        locks = detector.locks(t_s)
        detector.advance(np.array([lock if lock is not None else x for lock, x in zip(locks, u)]))
        out.append(([(e.index, e.status, e.declared, e.reason) for e in events], locks,
                    detector.last_residual.tobytes(), detector.max_abs_residual.tobytes(),
                    detector.model.position.tobytes(), detector.model.velocity.tobytes()))
    return out


@pytest.mark.skipif(not compiled.enabled(), reason="kernels are not compiled here")
@pytest.mark.parametrize("path", VEHICLES, ids=["paper", "six_fan"])
def test_compiled_and_interpreted_detectors_are_identical(path, monkeypatch: pytest.MonkeyPatch) -> None:
    vehicle = load_vehicle(path)
    assert detection_kernel.warm_up() == "compiled"
    for seed in (1, 2, 3):
        flown = _fly(vehicle, seed)
        with monkeypatch.context() as patch:
            patch.setattr(detection_kernel, "_load", dict)  # no kernels: the functions themselves, on lists
            interpreted = _fly(vehicle, seed)
        assert flown == interpreted
        events = [event for step in flown for event in step[0]]
        assert any(declared for _, _, declared, _ in events) and any(not declared for _, _, declared, _ in events)
