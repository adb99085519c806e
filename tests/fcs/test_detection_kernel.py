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


def _former_model_step(coefficients: tuple, position: list, velocity: list, values: list) -> tuple[list, list]:
    """The onboard model's step as fcs/detection.py wrote it before the kernels (d360c8a), kept as the oracle."""
    positions, velocities, clamped = [], [], False
    for (a11, a12, a21, a22, b1, b2, rate, rate_neg, move, move_neg, low, high), x, v, u in zip(
            coefficients, position, velocity, values):
        x_new = a11 * x + a12 * v + b1 * u
        v_new = a21 * x + a22 * v + b2 * u
        if v_new < rate_neg:
            v_new = rate_neg
        elif v_new > rate:
            v_new = rate
        change = x_new - x
        if change < move_neg:
            change = move_neg
        elif change > move:
            change = move
        x_new = x + change
        if x_new < low or x_new > high:
            clamped = True
        positions.append(x_new)
        velocities.append(v_new)
    if clamped:
        for j, (*_, low, high) in enumerate(coefficients):
            if positions[j] < low:
                positions[j], velocities[j] = low, 0.0
            elif positions[j] > high:
                positions[j], velocities[j] = high, 0.0
    return positions, velocities


def _former_counts(values, predicted, prev, off_thresholds, thresholds, counts, peak, healthy, settled, samples):
    """One sample's residuals, peaks and counters as fcs/detection.py wrote them before the kernels (d360c8a)."""
    off_count, stuck_count, slow_count = counts
    residual = [a - b for a, b in zip(values, predicted)]
    step = [a - b for a, b in zip(values, prev)]
    if settled:
        for j, (r, weight) in enumerate(zip(residual, healthy)):
            r = abs(r) * weight
            if r > peak[j]:
                peak[j] = r
    for j, (off_max, predicted_min) in enumerate(off_thresholds):
        off_count[j] = off_count[j] + 1 if values[j] <= off_max and predicted[j] >= predicted_min else 0
    for j, (still_max, stuck_res, slow_res) in enumerate(thresholds):
        r, change = residual[j], step[j]
        abs_r = abs(r)
        still = abs(change) <= still_max
        stuck_count[j] = stuck_count[j] + 1 if abs_r > stuck_res and still else 0
        chasing = not still and (change > 0.0) == (r < 0.0)
        slow_count[j] = slow_count[j] + 1 if abs_r > slow_res and chasing else 0
    due = settled and (max(off_count) >= samples[0] or max(stuck_count) >= samples[1] or max(slow_count) >= samples[2])
    return residual, due


@pytest.mark.parametrize("path", VEHICLES, ids=["paper", "six_fan"])
def test_the_kernels_are_the_former_list_arithmetic_bit_for_bit(path) -> None:
    """Both kernels (compiled where numba is) against the former per-step Python on random commands that saturate
    rates and positions, and readings that stay, lag, jump and sit on the OFF thresholds."""
    vehicle = load_vehicle(path)
    detector = FailureDetector(vehicle, 0.01)
    model = detector.model
    m, n = 2 * vehicle.n_thrusters, vehicle.n_thrusters
    coefficients = tuple(zip(*model._coefficients.tolist()))
    thresholds = detector._thresholds
    off_thresholds = tuple(zip(thresholds[detection_kernel.OFF_MEASURED_MAX, :n].tolist(),
                               thresholds[detection_kernel.OFF_PREDICTED_MIN, :n].tolist()))
    triples = tuple(zip(*thresholds[:3].tolist()))
    samples = detector._samples
    rng = np.random.default_rng(7)
    span = vehicle.u_max - vehicle.u_min
    position, velocity = model.position.tolist(), model.velocity.tolist()
    memory = np.zeros((detection_kernel.MEMORY_ROWS, m))
    memory[detection_kernel.HEALTHY] = rng.integers(0, 2, m).astype(float)
    counts = np.zeros((detection_kernel.COUNT_ROWS, m), dtype=np.int64)
    former_counts = [[0] * n, [0] * m, [0] * m]
    former_peak, prev = [0.0] * m, [0.0] * m
    reached = 0
    for k in range(4000):
        command = vehicle.u_min + span * rng.uniform(-0.2, 1.2, m) if k % 7 else model.position + 0.5 * span
        model.step(command)
        position, velocity = _former_model_step(coefficients, position, velocity, np.asarray(command).tolist())
        assert model.position.tolist() == position and model.velocity.tolist() == velocity, k
        kind = (k // 20) % 5  # blocks of one kind of reading: the counters run up
        values = np.array(position) + (0.0 if kind == 0 else rng.normal(0.0, 0.02 * kind, m) * span)
        if kind == 3:
            values[:n] = vehicle.u_min[:n] + rng.uniform(0.0, 0.03, n) * span[:n]  # around OFF's reading limit
        if kind == 4:
            values = np.array(prev)  # nothing moved: STUCK's evidence
        settled = k % 11 != 0
        residual, due = _former_counts(values.tolist(), position, prev, off_thresholds, triples, former_counts,
                                       former_peak, memory[detection_kernel.HEALTHY].tolist(), settled,
                                       samples.tolist())
        memory[detection_kernel.MEASURED] = prev
        got = detection_kernel.run_observe(np.ascontiguousarray(values), settled, n, samples, model.state_array(),
                                           thresholds, memory, counts)
        assert memory[detection_kernel.RESIDUAL].tolist() == residual, k
        assert memory[detection_kernel.PEAK].tolist() == former_peak, k
        assert counts[0, :n].tolist() == former_counts[0] and counts[1:].tolist() == former_counts[1:], k
        assert got == int(due), k
        reached += got
        prev = values.tolist()
    assert reached > 100  # the counters did reach their thresholds, often
