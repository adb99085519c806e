"""The control step's kernel (fcs/control/kernels.py) against the Python update it replaced, kept here as the oracle.

A seeded closed loop (eqs 6-11 with the virtual controls limited to a box, so the loop saturates and the integrators
are held while it does) with random setpoints, rejected setpoints, mode switches, position holds and gain changes.
At every step the oracle computes the output and the next memory from the memory the controller had (its
:class:`_Memory` snapshot); the controller's :meth:`update` (one kernel call) must match within 1e-12 relative, on
the compiled path and on the interpreted one (the kernel function itself, what ``VTOL_NO_NUMBA=1`` runs).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import pytest

from plumbing import compiled
from fcs.config import FcsConfig, VehicleConfig
from fcs.control import GAIN_NAMES, ControlMode, ControlOutput, FlightController, SetpointRejected
from fcs.control import kernels
from fcs.control.shaping import Ramp

DT = 0.01
DEG = math.pi / 180.0
REL_TOL = 1e-12
PATHS = ["compiled", "python"]


def _use_path(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Run the update on ``path``: the numba-compiled kernel or the same kernel interpreted on lists."""
    if path == "compiled":
        if not compiled.enabled():
            pytest.skip("numba is not installed or is disabled")
        assert kernels.load() is not None
        return
    monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    monkeypatch.setattr(kernels, "_compiled_kernel", None)
    assert kernels.kernel_path() == "python" and kernels.load() is None


# ----------------------------------------------------------------------------------------------------
# the oracle: FlightController.update and _demand as they were in Python (main 5e41e85), on a _Memory
# ----------------------------------------------------------------------------------------------------


def _rate_now(ramp: Ramp) -> float:
    if ramp.target > ramp.value:
        return ramp.rate_per_s
    if ramp.target < ramp.value:
        return -ramp.rate_per_s
    return 0.0


def _advanced(ramp: Ramp, dt: float) -> Ramp:
    value, target = ramp.value, ramp.target
    max_step = ramp.rate_per_s * dt
    remaining = target - value
    if abs(remaining) <= max_step:
        value = target
    else:
        value = value + math.copysign(max_step, remaining)
    return Ramp(value=value, target=target, rate_per_s=ramp.rate_per_s)


@dataclass
class Clips:
    """How often the oracle saw each branch (the flight must exercise them all)."""

    vx: int = 0
    h_dot: int = 0
    held: int = 0
    velocity_mode: int = 0
    transfer: int = 0  # position-mode steps with a switch's transfer term still decaying


def oracle(fc: FlightController, limits, state: np.ndarray, dt: float, hold: bool,  # type: ignore[no-untyped-def]
           clips: Clips) -> tuple[dict[str, float], object]:
    """The output fields and the next memory of one update from ``fc``'s memory now (not changing ``fc``)."""
    memory = fc._require()
    gains = fc.gains()
    inner = fc.inner_loop
    u, w, q, theta, x_m, z_m = (float(v) for v in state)
    if memory.mode == ControlMode.POSITION:
        e_x = memory.x.value - x_m
        e_h = memory.h.value - (-z_m)
        # the PI loops, then the transfer terms a switch to position mode left (GDN-6)
        vx = _rate_now(memory.x) + gains["OUT_K_XP"] * e_x + memory.x_integral_m_per_s + memory.x_transfer_m_per_s
        h_dot = _rate_now(memory.h) + gains["OUT_K_HP"] * e_h + memory.h_integral_m_per_s + memory.h_transfer_m_per_s
        h_dot_clipped = min(max(h_dot, -limits.descent_rate_max_m_per_s), limits.climb_rate_max_m_per_s)
        vx_clipped = min(max(vx, limits.airspeed_min_m_per_s), limits.airspeed_max_m_per_s)
        clips.vx += vx_clipped != vx
        clips.h_dot += h_dot_clipped != h_dot
        demand = (vx_clipped, -h_dot_clipped, 0.0, 0.0,
                  0.0 if vx_clipped != vx else gains["OUT_K_XI"] * e_x,
                  0.0 if h_dot_clipped != h_dot else gains["OUT_K_HI"] * e_h)
    else:
        clips.velocity_mode += 1
        v, lam = memory.airspeed.value, memory.flight_path.value
        v_dot, lam_dot = _rate_now(memory.airspeed), _rate_now(memory.flight_path)
        demand = (v * math.cos(lam), -v * math.sin(lam),
                  v_dot * math.cos(lam) - v * math.sin(lam) * lam_dot,
                  -v_dot * math.sin(lam) - v * math.cos(lam) * lam_dot, 0.0, 0.0)
    vx, vz, vx_dot, vz_dot, x_i_rate, h_i_rate = demand
    q_ref = _rate_now(memory.theta) + gains["OUT_K_THP"] * (memory.theta.value - theta)
    c, s = math.cos(theta), math.sin(theta)
    u_ref = vx * c - vz * s
    w_ref = vx * s + vz * c
    u_ref_dot = vx_dot * c - vz_dot * s - q * w_ref
    w_ref_dot = vx_dot * s + vz_dot * c + q * u_ref
    g, m, i_yy = inner.gravity_m_per_s2, inner.mass_kg, inner.inertia_yy_kg_m2
    f_u = -g * math.sin(theta) - q * w
    f_w = g * math.cos(theta) + q * u
    tau = (m * (-f_u + u_ref_dot + gains["NDI_K_U"] * (u_ref - u)),
           m * (-f_w + w_ref_dot + gains["NDI_K_W"] * (w_ref - w)),
           i_yy * (-0.0 + 0.0 + gains["NDI_K_Q"] * (q_ref - q)))
    position = memory.mode == ControlMode.POSITION
    expected = {
        "tau_c": tau, "y_ref": (u_ref, w_ref, q_ref), "y_ref_dot": (u_ref_dot, w_ref_dot, 0.0),
        "x_ref_m": memory.x.value if position else x_m, "h_ref_m": memory.h.value if position else -z_m,
        "vx_ref_m_per_s": vx, "vz_ref_m_per_s": vz, "theta_ref_rad": memory.theta.value, "q_ref_rad_per_s": q_ref,
    }
    x_integral, h_integral = memory.x_integral_m_per_s, memory.h_integral_m_per_s
    if position and not hold:
        x_integral += x_i_rate * dt
        h_integral += h_i_rate * dt
    clips.held += position and hold
    x_transfer, h_transfer = memory.x_transfer_m_per_s, memory.h_transfer_m_per_s
    if position:  # each decays at its loop's proportional gain
        x_transfer *= math.exp(-gains["OUT_K_XP"] * dt)
        h_transfer *= math.exp(-gains["OUT_K_HP"] * dt)
    clips.transfer += position and x_transfer != 0.0
    next_memory = memory._replace(
        time_s=memory.time_s + dt,
        x=_advanced(memory.x, dt) if position else memory.x,
        h=_advanced(memory.h, dt) if position else memory.h,
        theta=_advanced(memory.theta, dt),
        airspeed=memory.airspeed if position else _advanced(memory.airspeed, dt),
        flight_path=memory.flight_path if position else _advanced(memory.flight_path, dt),
        x_integral_m_per_s=x_integral,
        h_integral_m_per_s=h_integral,
        x_transfer_m_per_s=x_transfer,
        h_transfer_m_per_s=h_transfer,
    )
    return expected, next_memory


# ----------------------------------------------------------------------------------------------------
# the closed loop
# ----------------------------------------------------------------------------------------------------


def _plant_step(x: np.ndarray, tau: np.ndarray, m: float, g: float, i_yy: float, dt: float) -> np.ndarray:
    """Eqs (6)-(11), explicit Euler in 5 substeps (the test needs a loop that moves, not accuracy)."""
    h = dt / 5
    x = x.copy()
    for _ in range(5):
        u, w, q, th = x[0], x[1], x[2], x[3]
        c, s = math.cos(th), math.sin(th)
        x = x + h * np.array([tau[0] / m - g * s - q * w, tau[1] / m + g * c + q * u, tau[2] / i_yy, q,
                              u * c + w * s, w * c - u * s])
    return x


def _event(rng: np.random.Generator, fc: FlightController, x: np.ndarray) -> None:
    """One random rare event (rejections included: they must change nothing)."""
    kind = rng.integers(7)
    try:
        if kind == 0:
            fc.command_position(x_m=float(x[4] + rng.uniform(-300.0, 300.0)),
                                h_m=float(-x[5] + rng.uniform(-60.0, 60.0)),
                                x_rate_m_per_s=None if rng.random() < 0.5 else float(rng.uniform(0.5, 8.0)),
                                h_rate_m_per_s=None if rng.random() < 0.5 else float(rng.uniform(0.5, 8.0)),
                                state=x)
        elif kind == 1:
            fc.command_velocity(vx_m_per_s=float(rng.uniform(-6.0, 30.0)), vz_m_per_s=float(rng.uniform(-1.0, 1.0)),
                                state=x)
        elif kind == 2:
            fc.command_pitch(theta_rad=float(rng.uniform(-12.0, 12.0)) * DEG,
                             rate_rad_per_s=None if rng.random() < 0.5 else float(rng.uniform(0.001, 0.02)))
        elif kind == 3:
            fc.set_mode(ControlMode(int(rng.integers(2))), x)
        elif kind == 4:
            fc.hold(x)
        elif kind == 5:
            name = GAIN_NAMES[int(rng.integers(len(GAIN_NAMES)))]
            fc.set_gain(name, fc.gains()[name] * float(rng.uniform(0.5, 2.0)))
        else:
            fc.command_position(h_m=5000.0, state=x)  # outside Table 2: rejected
    except SetpointRejected:
        pass


def _compare(out: ControlOutput, expected: dict[str, float], step: int) -> float:
    worst = 0.0
    for name, want in expected.items():
        got = np.atleast_1d(np.asarray(getattr(out, name), dtype=float))
        ref = np.atleast_1d(np.asarray(want, dtype=float))
        error = float(np.max(np.abs(got - ref) / np.maximum(1.0, np.abs(ref))))
        assert error <= REL_TOL, (step, name, got, ref)
        worst = max(worst, error)
    return worst


def _memory_error(got, want) -> float:  # type: ignore[no-untyped-def]
    assert got.mode == want.mode
    pairs = [(got.time_s, want.time_s), (got.x_integral_m_per_s, want.x_integral_m_per_s),
             (got.h_integral_m_per_s, want.h_integral_m_per_s), (got.x_transfer_m_per_s, want.x_transfer_m_per_s),
             (got.h_transfer_m_per_s, want.h_transfer_m_per_s)]
    for name in ("x", "h", "theta", "airspeed", "flight_path"):
        a, b = getattr(got, name), getattr(want, name)
        pairs += [(a.value, b.value), (a.target, b.target), (a.rate_per_s, b.rate_per_s)]
    return max(abs(a - b) / max(1.0, abs(b)) for a, b in pairs)


def _fly(vehicle: VehicleConfig, fcs_settings: FcsConfig, seed: int, steps: int) -> tuple[list[ControlOutput], Clips]:
    rng = np.random.default_rng(seed)
    fc = FlightController(vehicle, fcs_settings)
    m, g, i_yy = vehicle.mass_kg, vehicle.gravity_m_per_s2, vehicle.inertia_yy_kg_m2
    tau_low = np.array([-0.3 * m * g, -1.15 * m * g, -0.05 * m * g])  # a box that the manoeuvres saturate
    tau_high = np.array([0.3 * m * g, -0.85 * m * g, 0.05 * m * g])
    x = np.array([0.5, 0.0, 0.0, 1.0 * DEG, 0.0, -1000.0])
    fc.reset(x, 0.0)
    clips = Clips()
    outputs = []
    hold = False
    worst = 0.0
    for step in range(steps):
        if rng.random() < 0.01:
            _event(rng, fc, x)
        expected, next_memory = oracle(fc, fcs_settings.pilot_limits, x, DT, hold, clips)
        out = fc.update(x, DT, hold_integrators=hold)
        worst = max(worst, _compare(out, expected, step), _memory_error(fc._require(), next_memory))
        assert worst <= REL_TOL, step
        outputs.append(out)
        tau = np.clip(out.tau_c, tau_low, tau_high)
        hold = bool(np.any(tau != out.tau_c))  # the allocator's "saturated": integrators held the next step
        x = _plant_step(x, tau, m, g, i_yy, DT)
    return outputs, clips


@pytest.mark.parametrize("path", PATHS)
def test_update_matches_the_python_oracle_in_a_saturating_closed_loop(
        path: str, vehicle: VehicleConfig, fcs_settings: FcsConfig, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    _, clips = _fly(vehicle, fcs_settings, seed=22, steps=6000)
    # every branch flown: both clips of the demand, held integrators, velocity mode
    assert clips.vx >= 20 and clips.h_dot >= 20 and clips.held >= 20 and clips.velocity_mode >= 200, clips
    assert clips.transfer >= 200, clips


def test_compiled_and_interpreted_agree(vehicle: VehicleConfig, fcs_settings: FcsConfig,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    if not compiled.enabled():
        pytest.skip("numba is not installed or is disabled")
    compiled_run, _ = _fly(vehicle, fcs_settings, seed=7, steps=1500)
    _use_path("python", monkeypatch)
    interpreted_run, _ = _fly(vehicle, fcs_settings, seed=7, steps=1500)
    for a, b in zip(compiled_run, interpreted_run):
        for name in ("tau_c", "y_ref", "y_ref_dot"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=REL_TOL, atol=REL_TOL)


@pytest.mark.parametrize("path", PATHS)
def test_a_refused_update_changes_nothing(path: str, vehicle: VehicleConfig, fcs_settings: FcsConfig,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    fc = FlightController(vehicle, fcs_settings)
    x = np.array([1.0, 0.0, 0.0, 0.0, 0.0, -1000.0])
    fc.reset(x, 0.0)
    fc.command_position(x_m=50.0, h_m=1010.0, state=x)
    fc.update(x, DT)
    before = fc._require()
    for bad, dt, match in ((np.array([1.0, math.nan, 0.0, 0.0, 0.0, -1000.0]), DT, "finite"),
                           (np.zeros(5), DT, "shape"), (x, 0.0, "dt_s"), (x, math.inf, "dt_s")):
        with pytest.raises(ValueError, match=match):
            fc.update(bad, dt)
        assert fc._require() == before
    twin = copy.deepcopy(fc)  # a copy keeps its own memory
    strided = np.repeat(x, 2)[::2]  # a non-contiguous state is taken as any other
    assert not strided.flags.c_contiguous
    np.testing.assert_array_equal(fc.update(strided, DT).tau_c, twin.update(x, DT).tau_c)
    assert fc._require() == twin._require() != before


def test_the_kernel_is_loaded_with_the_controller_and_closed(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    """Built, the controller has the compiled kernel loaded (no step pays for it), one specialisation, closed to
    compilation: a writeable or read-only state, writeable memory, read-only constants all take it."""
    if not compiled.enabled():
        pytest.skip("numba is not installed or is disabled")
    fc = FlightController(vehicle, fcs_settings)
    kernel = kernels._compiled_kernel
    assert kernel is not None and kernels.kernel_path() == "compiled" and len(kernel.signatures) == 1
    x = np.array([1.0, 0.0, 0.0, 0.0, 0.0, -1000.0])
    fc.reset(x, 0.0)
    fc.update(x, DT)
    x.setflags(write=False)
    fc.update(x, DT)
    assert len(kernel.signatures) == 1
