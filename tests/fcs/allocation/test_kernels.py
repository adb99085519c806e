"""The allocation kernels give numpy's bits: each against the numpy expression it replaced, compiled and interpreted.

The flown numbers must not move (docs/decisions/allocators.md ALL-9), so the comparison is byte for byte on
seeded random inputs that include zero thrusts (signed zeros), locked actuators, bounds met exactly and the paper
and six-fan sizes. The interpreted path is the kernel functions themselves (what ``VTOL_NO_NUMBA=1`` runs).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcs import compiled
from fcs.allocation import kernels

ROOT = Path(__file__).resolve().parents[3]
TOL = kernels.BOUND_TOL
PATHS = ["python"] + (["compiled"] if compiled.enabled() else [])


@pytest.fixture(params=PATHS)
def k(request: pytest.FixtureRequest) -> dict[str, object]:
    if request.param == "compiled":
        return kernels.load()
    return {f.__name__: f for f in kernels._KERNELS}


def same(a: object, b: object) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def cases(count: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = (2, 6, 1, 3)[i % 4]
        thrust = rng.uniform(0.0, 20.0, n) * (rng.uniform(size=n) > 0.2)
        thrust[rng.uniform(size=n) < 0.1] *= -1.0  # -0.0 and negative thrusts
        tilt = rng.uniform(-0.5, math.pi, n)
        tilt[rng.uniform(size=n) < 0.1] = -0.0
        yield n, np.concatenate([thrust, tilt]), rng.normal(0.0, 0.3, n), rng


def numpy_tau(u: np.ndarray, x: np.ndarray) -> np.ndarray:
    n = x.shape[0]
    thrust, tilt = u[:n], u[n:]
    tz = thrust * np.sin(tilt)
    return np.array([(thrust * np.cos(tilt)).sum(), -tz.sum(), x @ tz])


def first_step_not_worse(cost, du: np.ndarray, halvings: int) -> float:  # type: ignore[no-untyped-def]
    """The line search the damping kernels replace, written out: the largest ``2**-j`` (``j <= halvings``) whose
    step ``2**-j du`` costs no more than the zero step; 0.0 when none does."""
    reference, alpha = cost(np.zeros_like(du)), 1.0
    for _ in range(halvings + 1):
        if cost(alpha * du) <= reference:
            return alpha
        alpha *= 0.5
    return 0.0


def test_fma_is_rounded_once() -> None:
    a, b = 1.0 + 2.0**-30, 1.0 - 2.0**-30
    assert compiled.fma(a, b, -1.0) == -(2.0**-60)  # a * b rounds to 1.0 in two steps, and the difference is lost
    assert a * b - 1.0 == 0.0


def test_sum_and_dot_follow_numpy() -> None:
    rng = np.random.default_rng(1)
    for size in list(range(0, 41)) + [127, 128, 200]:
        a = rng.normal(size=size) * 10.0 ** rng.uniform(-3, 3, size)
        b = rng.normal(size=size)
        if size <= 128:  # numpy recurses beyond 128 terms, the kernel does not (fans are fewer)
            assert same(kernels.add_reduce(a, 0, size), a.sum()), size
        if size < 16:
            assert same(kernels.dot(a, 0, b, 0, size), a @ b), size
    assert same(kernels.add_reduce(np.array([-0.0, -0.0]), 0, 2), np.array([-0.0, -0.0]).sum())


def test_tau_and_jacobian(k: dict) -> None:
    for n, u, x, _ in cases(400):
        out = np.empty(3)
        k["tau_kernel"](u, x, out)
        assert same(out, numpy_tau(u, x))
        jacobian, tau_out = np.empty((3, 2 * n)), np.empty(3)
        k["linearise_kernel"](u, x, jacobian, tau_out)
        thrust, tilt = u[:n], u[n:]
        c, s = np.cos(tilt), np.sin(tilt)
        expected = np.empty((3, 2 * n))
        expected[0, :n], expected[0, n:] = c, -thrust * s
        expected[1, :n], expected[1, n:] = -s, -thrust * c
        expected[2, :n], expected[2, n:] = x * s, x * thrust * c
        assert same(jacobian, expected) and same(tau_out, out)


def test_gram_and_its_rank_check(k: dict) -> None:
    for n, u, x, rng in cases(300):
        a = np.empty((3, 2 * n))
        k["linearise_kernel"](u, x, a, np.empty(3))
        a[:, rng.uniform(size=2 * n) < 0.2] = 0.0
        gram = np.empty((3, 3))
        scale, clearly = k["gram_kernel"](a, gram)
        assert same(gram, a @ a.T)
        assert scale == float(np.diagonal(a @ a.T).max())
        if clearly:  # then numpy's Cholesky test passes
            factor = np.linalg.cholesky(a @ a.T)
            assert float(np.min(np.diagonal(factor))) ** 2 > 1e-10 * scale
    gram = np.empty((3, 3))
    assert k["gram_kernel"](np.zeros((3, 4)), gram) == (0.0, False)
    assert k["gram_kernel"](np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), gram)[1] is False  # rank 2


def test_sample_project_and_finish(k: dict) -> None:
    for n, u, x, rng in cases(300):
        m = 2 * n
        u_min = -rng.uniform(0.0, 2.0, m)
        u_max = rng.uniform(0.0, 2.0, m)
        step = rng.uniform(0.01, 0.5, m)
        u_cmd = np.clip(rng.normal(0.0, 1.5, m), u_min - 0.3, u_max + 0.3)
        u_cmd[rng.uniform(size=m) < 0.2] = u_max[0]
        lock = np.where(rng.uniform(size=m) < 0.25, rng.normal(size=m), np.nan)
        lock_command = np.where(np.isnan(lock), np.nan, rng.normal(size=m))
        bounds, locked = np.empty((5, m)), np.empty(m, dtype=bool)
        any_locked = k["sample_kernel"](u_cmd, lock, u_min, u_max, step, bounds, locked)
        is_locked = ~np.isnan(lock)
        u_model = np.where(is_locked, lock, u_cmd)
        box_min, box_max = np.where(is_locked, lock, u_min), np.where(is_locked, lock, u_max)
        du_lo = np.minimum(np.maximum(box_min - u_model, -step), step)
        du_hi = np.minimum(np.maximum(box_max - u_model, -step), step)
        assert any_locked == bool(is_locked.any()) and same(locked, is_locked)
        assert same(bounds, np.vstack([u_model, du_lo, du_hi, u_model + du_lo, u_model + du_hi]))
        lower, upper = u_model + du_lo, u_model + du_hi

        proposed = u_model + rng.normal(0.0, 0.3, m)
        proposed[rng.uniform(size=m) < 0.2] = lower[0]
        if rng.uniform() < 0.1:
            proposed[0] = np.nan
        out = np.empty(m)
        code = k["project_kernel"](proposed, u_model, lower, upper, locked, out)
        sound = bool(np.all(np.isfinite(proposed)))
        held = np.where(is_locked, u_model, np.where(np.isfinite(proposed), proposed, u_model))
        expected = np.minimum(np.maximum(held, lower), upper)
        assert same(out, expected)
        assert code == (2 if not sound else int(bool(np.max(np.abs(expected - held)) > TOL)))

        command, pos, rate, tau_out = np.empty(m), np.empty(m, np.int8), np.empty(m, np.int8), np.empty(3)
        k["finish_kernel"](expected, u_cmd, locked, any_locked, lock_command, u_min, u_max, step, x, command, pos,
                           rate, tau_out)
        target = np.clip(np.where(is_locked, lock_command, u_cmd), u_min, u_max)
        ramp = u_cmd + np.clip(target - u_cmd, -step, step)
        want = np.minimum(np.maximum(np.where(is_locked, ramp, expected), u_min), u_max)
        want_pos = np.zeros(m, dtype=np.int8)
        want_pos[np.abs(want - u_min) <= TOL] = -1
        want_pos[np.abs(want - u_max) <= TOL] = 1
        want_rate = np.zeros(m, dtype=np.int8)
        want_rate[np.abs(want - (u_cmd - step)) <= TOL] = -1
        want_rate[np.abs(want - (u_cmd + step)) <= TOL] = 1
        want_rate[want_pos != 0] = 0
        want_pos[is_locked] = 0
        want_rate[is_locked] = 0
        assert same(command, want) and same(pos, want_pos) and same(rate, want_rate)
        assert same(tau_out, numpy_tau(expected, x))


def test_weighted_damping(k: dict) -> None:
    gamma = 1e6
    for n, u, x, rng in cases(200):
        m = 2 * n
        du = rng.normal(0.0, 0.2, m)
        du_pref = rng.normal(0.0, 0.2, m)
        tau_c = numpy_tau(u + rng.normal(0.0, 0.1, m), x)
        wv, wu = rng.uniform(0.5, 10.0, 3), rng.uniform(0.5, 3.0, m)
        Wv, Wu = np.diag(wv), np.diag(wu)

        def cost(step: np.ndarray) -> float:  # ca2.IncrementalAllocator._damping's weighted cost
            primary = Wv @ (numpy_tau(u + step, x) - tau_c)
            secondary = Wu @ (step - du_pref)
            return float(gamma * primary @ primary + secondary @ secondary)

        expected = first_step_not_worse(cost, du, halvings=8)
        assert k["weighted_damping_kernel"](u, du, du_pref, tau_c, wv, wu, gamma, x, 8) == expected


def test_cartesian_box(k: dict) -> None:
    for n, u, _, rng in cases(300):
        t0, g0 = u[:n], u[n:]
        d = [rng.uniform(-0.3, 0.0, n), rng.uniform(0.0, 0.3, n), rng.uniform(-0.1, 0.0, n), rng.uniform(0.0, 0.1, n)]
        for a in d:
            a[rng.uniform(size=n) < 0.2] = 0.0
        lower, upper = np.empty(2 * n), np.empty(2 * n)
        k["cartesian_box_kernel"](t0, g0, *d, lower, upper)
        c, s = np.cos(g0), np.sin(g0)
        cx = np.vstack([t0 * c + d_t * c - d_g * t0 * s for d_t in d[:2] for d_g in d[2:]])
        cz = np.vstack([t0 * s + d_t * s + d_g * t0 * c for d_t in d[:2] for d_g in d[2:]])
        assert same(lower, np.concatenate([cx.min(axis=0), cz.min(axis=0)]))
        assert same(upper, np.concatenate([cx.max(axis=0), cz.max(axis=0)]))


def test_compiled_kernels_take_read_only_inputs() -> None:
    if not compiled.enabled():
        pytest.skip("numba not available")
    u, x = np.array([10.0, 11.0, 1.5, 1.6]), np.array([0.3, -0.4])
    u.flags.writeable = False
    out = np.empty(3)
    kernels.load()["tau_kernel"](u, x, out)  # a mix of read-only and writeable inputs: no compilation needed
    assert same(out, numpy_tau(u, x))


def _drawn_like(template: object, rng: np.random.Generator) -> object:
    """A seeded array of ``template``'s shape, dtype and flags (scalars as they are)."""
    if not isinstance(template, np.ndarray):
        return template
    if template.dtype == bool:
        drawn = rng.uniform(size=template.shape) > 0.5
    elif template.dtype == np.int8:
        drawn = rng.integers(-1, 2, template.shape).astype(np.int8)
    else:
        drawn = rng.uniform(-3.0, 3.0, template.shape)
    drawn.flags.writeable = template.flags.writeable
    return drawn


@pytest.mark.parametrize("m", [4, 12])
def test_one_read_only_specialisation_serves_writeable_read_only_and_mixed_inputs_alike(m: int) -> None:
    """load() specialises each kernel once, with read-only inputs (docs/decisions/solver.md
    SOL-7): the allocators pass writeable inputs, read-only ones and mixes of both, and each
    gives the same return value and outputs, byte for byte, without adding a specialisation."""
    if not compiled.enabled():
        pytest.skip("numba not available")
    from numba.core import types

    loaded = kernels.load()
    rng = np.random.default_rng(29)
    for name, template in kernels._examples(m).items():
        kernel = loaded[name]
        (signature,) = kernel.signatures
        inputs = [i for i, a in enumerate(template) if isinstance(a, np.ndarray) and not a.flags.writeable]
        assert inputs, name
        assert all(isinstance(signature[i], types.Array) and not signature[i].mutable for i in inputs), name
        drawn = [_drawn_like(a, rng) for a in template]
        results = []
        for mode in ("read-only", "writeable", "mixed"):
            args = [a.copy() if isinstance(a, np.ndarray) else a for a in drawn]  # copies are writeable
            for j, i in enumerate(inputs):
                args[i].flags.writeable = mode == "writeable" or (mode == "mixed" and j % 2 == 1)
            returned = kernel(*args)
            results.append((returned, [a.tobytes() for a in args if isinstance(a, np.ndarray)]))
        assert results[0] == results[1] == results[2], name
        assert len(kernel.signatures) == 1, name


_CONVERSIONS_AFTER_LOAD = """
import numba, numpy as np
from fcs.allocation import kernels, wls
loaded = kernels.load()
solver = wls._kernel()
missing = []
for kernel, template in [(loaded[name], args) for name, args in kernels._examples(4).items()] + [
        (solver, [np.ones((3, 4)), np.zeros(3), np.zeros(4, np.int8)])]:
    (signature,) = kernel.signatures
    for a in template:
        if isinstance(a, np.ndarray) and not a.flags.writeable or kernel is solver:
            formal = next(t for t in signature if t == numba.typeof(a) or t == numba.typeof(a).copy(readonly=True))
            if kernel.typingctx.tm.check_compatible(numba.typeof(np.array(a)), formal) is None:
                missing.append((kernel.__name__, str(formal)))
print(missing)
"""


def test_load_registers_the_writeable_conversions_before_any_step() -> None:
    """numba looks up the writeable -> read-only conversion on a type's first converting call
    (docs/performance.md, "Start-up"): load() and the solver's loader make that call, so in a fresh process every
    writeable input type is registered before the first control step (docs/decisions/solver.md SOL-7)."""
    if not compiled.enabled():
        pytest.skip("numba not available")
    done = subprocess.run([sys.executable, "-c", _CONVERSIONS_AFTER_LOAD], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600, check=True)
    assert done.stdout.strip() == "[]", done.stdout + done.stderr


def test_polar_virtual_controls_and_jacobian(k: dict) -> None:
    for n, u, x, rng in cases(300):
        thrust, tilt = u[:n], u[n:]
        sums = np.empty(4)
        k["polar_sums_kernel"](u, x, sums)
        tz = thrust * np.sin(tilt)
        sx, sz = float(np.sum(thrust * np.cos(tilt))), float(np.sum(tz))
        assert same(sums, np.array([sx, sz, float(np.sum(x * tz)), np.hypot(sx, sz)]))
        direction, force = float(np.arctan2(sz, sx)), float(np.hypot(sx, sz))
        defined = force > 1e-9 and bool(rng.uniform() < 0.8)  # as polar_virtual_jacobian calls it
        jacobian = np.empty((3, 2 * n))
        k["polar_rows_kernel"](u, x, direction, force, defined, jacobian)
        e = tilt - direction
        row_g = np.concatenate([np.sin(e), thrust * np.cos(e)]) / force if defined else np.zeros(2 * n)
        expected = np.vstack([np.concatenate([np.cos(e), -thrust * np.sin(e)]), row_g,
                              np.concatenate([x * np.sin(tilt), x * thrust * np.cos(tilt)])])
        assert same(jacobian, expected)


def test_wrap_angle_is_remainder_on_angle_differences() -> None:
    from fcs.allocation.ca3 import wrap_angle

    rng = np.random.default_rng(11)
    full = 2.0 * math.pi
    edges = [0.0, -0.0, math.pi, -math.pi, full, -full, math.nextafter(math.pi, 4.0), math.nextafter(-math.pi, -4.0),
             math.nextafter(full, 0.0), math.nextafter(-full, 0.0), 1e-300, -1e-300]
    for a in edges + rng.uniform(-full, full, 20_000).tolist():
        assert same(kernels.wrap_angle(a), wrap_angle(a)), a
    assert math.isnan(kernels.wrap_angle(math.nextafter(full, 7.0)))
    assert math.isnan(kernels.wrap_angle(-7.0))


def test_polar_damping(k: dict) -> None:
    """CA3's line search (:meth:`fcs.allocation.ca3.Ca3Allocator._weighted_damping`): the two kernels around numpy's
    arctan2 against the generic path (ca2.IncrementalAllocator._damping's weighted cost on ca3's polar residual)."""
    from fcs.allocation import effectors
    from fcs.allocation.ca3 import DIRECTION_MIN_FORCE_N, wrap_angle

    gamma = 1e6
    taken = {"1": 0, "<1": 0, "0": 0}
    for i, (n, u, x, rng) in enumerate(cases(400, seed=5)):
        m = 2 * n
        du = rng.normal(0.0, (0.2, 0.02, 0.002)[i % 3], m)
        du_pref = rng.normal(0.0, 0.2, m)
        p_c = effectors.cartesian_demand_to_polar(numpy_tau(u + rng.normal(0.0, 0.05, m), x))
        if i % 7 == 0:
            p_c[0] = 0.0  # no demanded direction
        wv = np.diag(rng.uniform(0.5, 10.0, 3))
        if i % 2:  # the cartesian weighting's full matrix (Wv J_h at the demand)
            c, s = math.cos(p_c[1]), math.sin(p_c[1])
            wv = wv @ np.array([[c, -p_c[0] * s, 0.0], [-s, -p_c[0] * c, 0.0], [0.0, 0.0, 1.0]])
        wu = rng.uniform(0.5, 3.0, m)

        def cost(step: np.ndarray) -> float:
            p = effectors.polar_virtual_controls(u + step, x)
            residual = p - p_c
            if p_c[0] > DIRECTION_MIN_FORCE_N and p[0] > DIRECTION_MIN_FORCE_N:
                residual[1] = wrap_angle(float(residual[1]))
            else:
                residual[1] = 0.0
            primary = wv @ residual
            secondary = np.diag(wu) @ (step - du_pref)
            return float(gamma * primary @ primary + secondary @ secondary)

        expected = first_step_not_worse(cost, du, halvings=8)
        sums = np.empty((5, 10))
        k["polar_steps_kernel"](u, du, du_pref, wu, x, 8, sums)
        got = k["polar_damping_kernel"](sums, np.arctan2(sums[1], sums[0]), p_c, wv, gamma, DIRECTION_MIN_FORCE_N)
        assert got == expected, (i, got, expected)
        taken["1" if got == 1.0 else "0" if got == 0.0 else "<1"] += 1
    assert min(taken.values()) >= 20, taken  # every outcome of the search is exercised


@pytest.mark.skipif(not compiled.enabled(), reason="numba not available")
@pytest.mark.parametrize("method", ["pinv", "ca1", "ca2", "ca3"])
def test_allocators_fly_the_same_bits_on_both_paths(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A saturating sequence with a stuck tilt from sample 60: every result field byte for byte, the interpreted
    kernels (what VTOL_NO_NUMBA=1 runs) against the compiled ones."""
    from fcs.allocation import make_allocator
    from fcs.config import load_fcs, load_vehicle

    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    settings = load_fcs(ROOT / "configs" / "fcs.toml")
    weight_n = vehicle.mass_kg * vehicle.gravity_m_per_s2

    def fly() -> list[tuple[object, ...]]:
        allocator = make_allocator(method, vehicle, settings)
        allocator.reset(vehicle.hover_trim())
        rows = []
        for i in range(120):
            t = 0.01 * i
            if i == 60:
                allocator.set_locked(2, float(allocator.u_model[2]))
            r = allocator.allocate(np.array([6.0 * math.sin(3.0 * t), -1.3 * weight_n * (1.0 + 0.3 * math.sin(t)),
                                             2.0 * math.sin(2.0 * t)]))
            rows.append((r.u.tobytes(), r.iterations, r.converged, r.solver_working_set.tobytes(),
                         r.position_bound.tobytes(), r.rate_bound.tobytes(), r.tau_achieved.tobytes(), r.projected))
        return rows

    compiled_rows = fly()
    monkeypatch.setattr(kernels, "_loaded", {f.__name__: f for f in kernels._KERNELS})
    assert fly() == compiled_rows
