"""The allocation kernels against independent oracles, compiled and interpreted, with stated tolerances.

Oracles: the closed forms of architecture §0 summed with ``math.fsum`` (exactly rounded), central finite differences for
the Jacobians, hand-worked bounds and projections, and the line searches written out with numpy. No test here
asserts numpy's or BLAS's bit patterns: a kernel's sum may round differently from numpy's, so every arithmetic
result is held to a tolerance (``REL``: a few ulps of the sum of the terms' magnitudes). Exact equality is asserted
only where the result is a selection (a bound, a clamp, a flag, a chosen step length away from a tie).
The interpreted path is the kernel functions themselves (what ``VTOL_NO_NUMBA=1`` runs).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plumbing import compiled
from fcs.allocation import fused, kernels

ROOT = Path(__file__).resolve().parents[3]
TOL = kernels.BOUND_TOL
PATHS = ["python"] + (["compiled"] if compiled.enabled() else [])
REL = 1e-13
"""Relative tolerance of a kernel's sum against the exactly rounded one, on the sum of the terms' magnitudes
(a sequential sum of 16 terms errs by at most ~16 ulps of that: 4e-15)."""
FD_TOL = 1e-6
"""Finite-difference Jacobians (step 1e-6, central) agree with the analytic ones to about 1e-9 here; 1e-6 absolute
on entries of size up to ~20 leaves room and still catches any wrong sign or factor."""


@pytest.fixture(params=PATHS)
def k(request: pytest.FixtureRequest) -> dict[str, object]:
    if request.param == "compiled":
        return kernels.load()
    return {f.__name__: f for f in kernels._KERNELS}


def cases(count: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = (2, 6, 1, 3, 8)[i % 5]
        thrust = rng.uniform(0.0, 20.0, n) * (rng.uniform(size=n) > 0.2)
        thrust[rng.uniform(size=n) < 0.1] *= -1.0  # -0.0 and negative thrusts
        tilt = rng.uniform(-0.5, math.pi, n)
        tilt[rng.uniform(size=n) < 0.1] = -0.0
        yield n, np.concatenate([thrust, tilt]), rng.normal(0.0, 0.3, n), rng


def oracle_tau(u: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[sum T cos G, -sum T sin G, sum x T sin G]`` (architecture §0) exactly rounded, and each row's sum of magnitudes."""
    n = len(x)
    fx = [float(u[i]) * math.cos(u[n + i]) for i in range(n)]
    fz = [float(u[i]) * math.sin(u[n + i]) for i in range(n)]
    mm = [float(x[i]) * fz[i] for i in range(n)]
    value = np.array([math.fsum(fx), -math.fsum(fz), math.fsum(mm)])
    size = np.array([math.fsum(map(abs, fx)), math.fsum(map(abs, fz)), math.fsum(map(abs, mm))])
    return value, size


def assert_tau(got: np.ndarray, u: np.ndarray, x: np.ndarray) -> None:
    value, size = oracle_tau(u, x)
    assert np.all(np.abs(np.asarray(got) - value) <= REL * size + 1e-300), (got, value)


def finite_difference(function, u: np.ndarray, h: float = 1e-6, angle_row: int = -1) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Central differences; the difference of ``angle_row`` (an angle in (-pi, pi]) is taken across the cut."""
    columns = []
    for j in range(u.shape[0]):
        e = np.zeros_like(u)
        e[j] = h
        difference = function(u + e) - function(u - e)
        if angle_row >= 0:
            difference[angle_row] = math.remainder(difference[angle_row], 2.0 * math.pi)
        columns.append(difference / (2.0 * h))
    return np.column_stack(columns)


def assert_line_search(got: float, costs: list[float], reference: float) -> None:
    """``got`` is the first ``2**-j`` whose cost is not above ``reference`` (0.0 when none is), up to ties within
    rounding: a candidate within ``1e-12`` (relative) of the reference may go either way."""
    tie = 1e-12 * (abs(reference) + 1e-300)
    alphas = [2.0**-j for j in range(len(costs))]
    chosen = len(costs) if got == 0.0 else alphas.index(got)
    for cost in costs[:chosen]:  # every longer step was refused: above the reference, or a tie
        assert cost > reference - tie, (got, costs, reference)
    if chosen < len(costs):
        assert costs[chosen] <= reference + tie, (got, costs, reference)


def first_step_not_worse(cost, du: np.ndarray, halvings: int) -> float:  # type: ignore[no-untyped-def]
    reference, alpha = cost(np.zeros_like(du)), 1.0
    for _ in range(halvings + 1):
        if cost(alpha * du) <= reference:
            return alpha
        alpha *= 0.5
    return 0.0


def test_tau_against_the_closed_form(k: dict) -> None:
    for n, u, x, _ in cases(500):
        out = np.empty(3)
        k["tau_kernel"](u, x, out)
        assert_tau(out, u, x)
    out = np.empty(3)  # a hand-worked case: the paper vehicle hovering, both fans up, 4.905 N each
    k["tau_kernel"](np.array([4.905, 4.905, math.pi / 2, math.pi / 2]), np.array([1.0, -1.0]), out)
    assert abs(out[0]) < 1e-15 and out[1] == pytest.approx(-9.81, abs=1e-14) and abs(out[2]) < 1e-15


def test_jacobian_against_finite_differences(k: dict) -> None:
    for n, u, x, _ in cases(300):
        jacobian, tau_out = np.empty((3, 2 * n)), np.empty(3)
        k["linearise_kernel"](u, x, jacobian, tau_out)
        assert_tau(tau_out, u, x)
        expected = finite_difference(lambda v: oracle_tau(v, x)[0], u)
        assert np.max(np.abs(jacobian - expected)) <= FD_TOL, np.max(np.abs(jacobian - expected))


MIN_NORM_TOL = 1e-8
"""The minimum-norm kernel against numpy's SVD pseudo-inverse, relative to ``|a^+| |b|``: the kernel answers only
when every squared Cholesky pivot of ``a a^T`` exceeds 1e-6 of its largest diagonal entry, so ``cond(a a^T)`` is at
most ~1e6 there and both sides err by ~1e6 ulps at worst (2e-10); 1e-8 leaves room and catches any wrong term."""


def test_minimum_norm_kernel_is_the_pseudo_inverse_and_its_rank_check(k: dict) -> None:
    answered = 0
    for n, u, x, rng in cases(300):
        a = np.empty((3, 2 * n))
        k["linearise_kernel"](u, x, a, np.empty(3))
        a[:, rng.uniform(size=2 * n) < 0.2] = 0.0
        b = rng.normal(0.0, 10.0, 3)
        out = np.full(2 * n, np.nan)
        if 3 > 2 * n:
            continue  # the kernel is for k <= m
        clearly = k["minimum_norm_kernel"](a, b, out)
        exact = np.array([[math.fsum(a[i] * a[j]) for j in range(3)] for i in range(3)])
        scale = float(np.diagonal(exact).max())
        if clearly:  # then a Cholesky factorisation passes with a wide margin, and out is a^+ b
            answered += 1
            factor = np.linalg.cholesky(exact)
            assert float(np.min(np.diagonal(factor))) ** 2 > 1e-7 * scale
            pinv = np.linalg.pinv(a)
            oracle = pinv @ b
            assert np.max(np.abs(out - oracle)) <= MIN_NORM_TOL * float(np.max(np.abs(pinv)) * np.max(np.abs(b)))
        else:
            assert np.all(np.isnan(out))  # untouched: the caller takes the checked path
            assert scale == 0.0 or np.linalg.svd(exact, compute_uv=False)[-1] <= 1e-5 * scale
    assert answered > 100
    out = np.empty(4)
    assert k["minimum_norm_kernel"](np.zeros((3, 4)), np.ones(3), out) is False
    assert k["minimum_norm_kernel"](np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.ones(3), np.empty(2)) is False
    a = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 3.0]])  # by hand: x = [1, 1, 0, 1]
    assert k["minimum_norm_kernel"](a, np.array([1.0, 2.0, 3.0]), out) is True
    assert np.array_equal(out, [1.0, 1.0, 0.0, 1.0])


def test_sample_bounds_hand_worked(k: dict) -> None:
    """Three actuators: free inside its box, free near its upper limit, locked outside its rate reach."""
    u_cmd = np.array([1.0, 4.95, 0.3])
    lock = np.array([np.nan, np.nan, 0.0])
    u_min, u_max, step = np.array([0.0, 0.0, -0.5]), np.array([5.0, 5.0, 1.5]), np.array([0.04, 0.1, 0.2])
    bounds, locked = np.empty((5, 3)), np.empty(3, dtype=bool)
    assert k["sample_kernel"](u_cmd, lock, u_min, u_max, step, bounds, locked) is True
    assert locked.tolist() == [False, False, True]
    assert bounds[0].tolist() == [1.0, 4.95, 0.0]  # the locked one sits at its lock
    assert bounds[1].tolist() == [-0.04, -0.1, 0.0] and bounds[2].tolist() == pytest.approx([0.04, 0.05, 0.0])
    assert bounds[3].tolist() == pytest.approx([0.96, 4.85, 0.0]) and bounds[4].tolist() == pytest.approx([1.04, 5.0, 0.0])
    assert bounds[4, 1] == 5.0  # the upper bound is the position limit itself: 4.95 + (5.0 - 4.95)


def test_project_and_finish_hand_worked(k: dict) -> None:
    u_model = np.array([1.0, 2.0, 0.5, 0.7])
    lower, upper = np.array([0.9, 1.9, 0.4, 0.7]), np.array([1.1, 2.1, 0.6, 0.7])
    locked = np.array([False, False, False, True])
    out = np.empty(4)
    assert k["project_kernel"](np.array([1.05, 2.0, 0.55, 0.7]), u_model, lower, upper, locked, out) == 0
    assert out.tolist() == [1.05, 2.0, 0.55, 0.7]
    assert k["project_kernel"](np.array([1.3, 1.0, 0.5, 9.0]), u_model, lower, upper, locked, out) == 1
    assert out.tolist() == [1.1, 1.9, 0.5, 0.7]  # clipped; the locked one held at its model position
    assert k["project_kernel"](np.array([np.nan, 2.0, np.inf, 0.7]), u_model, lower, upper, locked, out) == 2
    assert out.tolist() == [1.0, 2.0, 0.5, 0.7]

    n_x = np.array([1.0, -1.0])
    previous, u_min, u_max, step = u_model, np.zeros(4), np.array([5.0, 5.0, 1.7, 1.7]), np.array([0.1, 0.1, 0.1, 0.1])
    lock_command = np.array([np.nan, np.nan, np.nan, 1.0])
    command, pos, rate, tau_out = np.empty(4), np.empty(4, np.int8), np.empty(4, np.int8), np.empty(3)
    new_model = np.array([1.1, 1.9, 0.55, 0.7])
    k["finish_kernel"](new_model, previous, locked, True, lock_command, u_min, u_max, step, n_x, command, pos, rate,
                       tau_out)
    assert command.tolist() == pytest.approx([1.1, 1.9, 0.55, 0.8])  # the locked tilt ramps by one step to 1.0
    assert rate.tolist() == [1, -1, 0, 0] and pos.tolist() == [0, 0, 0, 0]
    assert_tau(tau_out, new_model, n_x)  # through the model position (the locked one at its lock)
    k["finish_kernel"](np.array([5.0, 0.0, 0.55, 0.7]), np.array([4.95, 0.05, 0.5, 0.7]), locked, True, lock_command,
                       u_min, u_max, step, n_x, command, pos, rate, tau_out)
    assert pos.tolist() == [1, -1, 0, 0] and rate.tolist() == [0, 0, 0, 0]  # position wins over rate


def test_sample_project_and_finish_random(k: dict) -> None:
    """Random cases: the bounds are within rounding of eqs 51-54; the projection and the command lie inside their
    boxes exactly and move only what they must; the flags mark the bounds met."""
    for n, u, x, rng in cases(300):
        m = 2 * n
        u_min = -rng.uniform(0.0, 2.0, m)
        u_max = rng.uniform(0.0, 2.0, m)
        step = rng.uniform(0.01, 0.5, m)
        u_cmd = np.clip(rng.normal(0.0, 1.5, m), u_min - 0.3, u_max + 0.3)
        lock = np.where(rng.uniform(size=m) < 0.25, rng.normal(size=m), np.nan)
        lock_command = np.where(np.isnan(lock), np.nan, rng.normal(size=m))
        bounds, locked = np.empty((5, m)), np.empty(m, dtype=bool)
        any_locked = k["sample_kernel"](u_cmd, lock, u_min, u_max, step, bounds, locked)
        is_locked = ~np.isnan(lock)
        u_model = np.where(is_locked, lock, u_cmd)
        box_min, box_max = np.where(is_locked, lock, u_min), np.where(is_locked, lock, u_max)
        du_lo = np.clip(box_min - u_model, -step, step)
        du_hi = np.clip(box_max - u_model, -step, step)
        assert any_locked == bool(is_locked.any()) and np.array_equal(locked, is_locked)
        assert np.array_equal(bounds[0], u_model)
        assert np.allclose(bounds[1:3], [du_lo, du_hi], rtol=0.0, atol=1e-15)
        assert np.allclose(bounds[3:5], [u_model + du_lo, u_model + du_hi], rtol=0.0, atol=1e-14)
        lower, upper = bounds[3], bounds[4]

        proposed = u_model + rng.normal(0.0, 0.3, m)
        if rng.uniform() < 0.1:
            proposed[0] = np.nan
        out = np.empty(m)
        code = k["project_kernel"](proposed, u_model, lower, upper, locked, out)
        held = np.where(is_locked | ~np.isfinite(proposed), u_model, proposed)
        assert np.all(out >= lower) and np.all(out <= upper)
        inside = (held >= lower) & (held <= upper)
        assert np.array_equal(out[inside], held[inside])  # nothing inside its box moves
        assert np.array_equal(out[~inside], np.where(held < lower, lower, upper)[~inside])
        sound = bool(np.all(np.isfinite(proposed)))
        assert code == (2 if not sound else int(bool(np.max(np.abs(out - held)) > TOL)))

        command, pos, rate, tau_out = np.empty(m), np.empty(m, np.int8), np.empty(m, np.int8), np.empty(3)
        k["finish_kernel"](out, u_cmd, locked, any_locked, lock_command, u_min, u_max, step, x, command, pos,
                           rate, tau_out)
        assert np.all(command >= u_min) and np.all(command <= u_max)
        target = np.clip(np.where(is_locked, lock_command, u_cmd), u_min, u_max)
        ramp = np.clip(u_cmd + np.clip(target - u_cmd, -step, step), u_min, u_max)
        want = np.where(is_locked, ramp, np.clip(out, u_min, u_max))
        assert np.allclose(command, want, rtol=0.0, atol=1e-14)
        at_pos = np.where(np.abs(command - u_max) <= TOL, 1, np.where(np.abs(command - u_min) <= TOL, -1, 0))
        at_rate = np.where(np.abs(command - (u_cmd + step)) <= TOL, 1,
                           np.where(np.abs(command - (u_cmd - step)) <= TOL, -1, 0))
        at_rate[at_pos != 0] = 0
        at_pos[is_locked], at_rate[is_locked] = 0, 0
        assert pos.tolist() == at_pos.tolist() and rate.tolist() == at_rate.tolist()
        assert_tau(tau_out, out, x)


def test_weighted_damping(k: dict) -> None:
    gamma = 1e6
    for n, u, x, rng in cases(200):
        m = 2 * n
        du = rng.normal(0.0, 0.2, m)
        du_pref = rng.normal(0.0, 0.2, m)
        tau_c = oracle_tau(u + rng.normal(0.0, 0.1, m), x)[0]
        wv, wu = rng.uniform(0.5, 10.0, 3), rng.uniform(0.5, 3.0, m)

        def cost(step: np.ndarray) -> float:  # ca2.IncrementalAllocator._damping's weighted cost
            primary = wv * (oracle_tau(u + step, x)[0] - tau_c)
            secondary = wu * (step - du_pref)
            return gamma * math.fsum(primary**2) + math.fsum(secondary**2)

        got = k["weighted_damping_kernel"](u, du, du_pref, tau_c, wv, wu, gamma, x, 8)
        assert_line_search(got, [cost(2.0**-j * du) for j in range(9)], cost(np.zeros(m)))


def test_cartesian_box(k: dict) -> None:
    for n, u, _, rng in cases(300):
        t0, g0 = u[:n], u[n:]
        d = [rng.uniform(-0.3, 0.0, n), rng.uniform(0.0, 0.3, n), rng.uniform(-0.1, 0.0, n), rng.uniform(0.0, 0.1, n)]
        for a in d:
            a[rng.uniform(size=n) < 0.2] = 0.0
        lower, upper = np.empty(2 * n), np.empty(2 * n)
        k["cartesian_box_kernel"](t0, g0, *d, lower, upper)
        c, s = np.cos(g0), np.sin(g0)
        cx = np.vstack([t0 * c + d_t * c - d_g * t0 * s for d_t in d[:2] for d_g in d[2:]])  # eqs 35, 37
        cz = np.vstack([t0 * s + d_t * s + d_g * t0 * c for d_t in d[:2] for d_g in d[2:]])  # eqs 36, 38
        assert np.allclose(lower, np.concatenate([cx.min(axis=0), cz.min(axis=0)]), rtol=0.0, atol=1e-13)
        assert np.allclose(upper, np.concatenate([cx.max(axis=0), cz.max(axis=0)]), rtol=0.0, atol=1e-13)
    lower, upper = np.empty(2), np.empty(2)  # hand-worked: T0 = 2 N straight up, +-0.5 N, +-0.1 rad
    k["cartesian_box_kernel"](np.array([2.0]), np.array([math.pi / 2]), np.array([-0.5]), np.array([0.5]),
                              np.array([-0.1]), np.array([0.1]), lower, upper)
    assert lower.tolist() == pytest.approx([-0.2, 1.5], abs=1e-15) and upper.tolist() == pytest.approx([0.2, 2.5])


def test_compiled_kernels_take_read_only_inputs() -> None:
    if not compiled.enabled():
        pytest.skip("numba not available")
    u, x = np.array([10.0, 11.0, 1.5, 1.6]), np.array([0.3, -0.4])
    u.flags.writeable = False
    out = np.empty(3)
    kernels.load()["tau_kernel"](u, x, out)  # a mix of read-only and writeable inputs: no compilation needed
    assert_tau(out, u, x)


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


@pytest.mark.parametrize("m", [4, 12, 16])
def test_one_read_only_specialisation_serves_writeable_read_only_and_mixed_inputs_alike(m: int) -> None:
    """load() specialises each kernel once, with read-only inputs (docs/decisions/solver.md
    SOL-7): the allocators pass writeable inputs, read-only ones and mixes of both, and each
    gives the same return value and outputs, byte for byte (one machine code: determinism), without adding a
    specialisation."""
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


def oracle_polar(u: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[hypot(S_x, S_z), atan2(S_z, S_x), M]`` from the exactly rounded sums (eqs 72-76)."""
    value, _ = oracle_tau(u, x)
    sx, sz = value[0], -value[1]
    return np.array([math.hypot(sx, sz), math.atan2(sz, sx), value[2]])


def test_polar_virtual_controls_and_jacobian(k: dict) -> None:
    for n, u, x, rng in cases(300):
        point = np.empty(3)
        k["polar_sums_kernel"](u, x, point)
        value, size = oracle_tau(u, x)
        force = math.hypot(value[0], value[1])
        assert abs(point[0] - force) <= REL * (size[0] + size[1]) + 1e-300
        assert abs(point[2] - value[2]) <= REL * size[2] + 1e-300
        if force > 1e-6:  # the direction is defined: within rounding of the sums over the force
            assert abs(point[1] - math.atan2(-value[1], value[0])) <= REL * (size[0] + size[1]) / force + 1e-15
        direction = point[1]
        defined = force > 1e-3 and bool(rng.uniform() < 0.8)  # as polar_virtual_jacobian calls it
        jacobian = np.empty((3, 2 * n))
        k["polar_rows_kernel"](u, x, direction, force, defined, jacobian)
        expected = finite_difference(lambda v: oracle_polar(v, x), u, angle_row=1)
        scale = np.array([1.0, 1.0 / max(force, 1e-3), 1.0])[:, None]  # the Gamma_tau row scales as 1 / F
        if not defined:
            expected[1] = 0.0
        assert np.max(np.abs(jacobian[2] - expected[2])) <= FD_TOL
        if force > 0.5:  # finite differences of hypot and atan2 need the force away from zero
            assert np.max(np.abs(jacobian[:2] - expected[:2]) / scale[:2]) <= 10.0 * FD_TOL


def test_wrap_angle_is_remainder_on_angle_differences() -> None:
    from fcs.allocation.ca3 import wrap_angle

    rng = np.random.default_rng(11)
    full = 2.0 * math.pi
    edges = [0.0, -0.0, math.pi, -math.pi, full, -full, math.nextafter(math.pi, 4.0), math.nextafter(-math.pi, -4.0),
             math.nextafter(full, 0.0), math.nextafter(-full, 0.0), 1e-300, -1e-300]
    for a in edges + rng.uniform(-full, full, 20_000).tolist():
        w = wrap_angle(a)
        assert -math.pi < w <= math.pi, a
        assert abs(w - math.remainder(a, full)) <= 1e-15 or abs(abs(w - math.remainder(a, full)) - full) <= 1e-15, a
    assert wrap_angle(-math.pi) == math.pi and wrap_angle(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0)


def test_polar_damping(k: dict) -> None:
    """CA3's line search (:meth:`fcs.allocation.ca3.Ca3Allocator._weighted_damping`) against the cost written out on
    the polar residual (the exactly rounded sums, the angle wrapped by ``math.remainder``)."""
    from fcs.allocation import effectors
    from fcs.allocation.ca3 import DIRECTION_MIN_FORCE_N

    gamma = 1e6
    taken = {"1": 0, "<1": 0, "0": 0}
    for i, (n, u, x, rng) in enumerate(cases(400, seed=5)):
        m = 2 * n
        du = rng.normal(0.0, (0.2, 0.02, 0.002)[i % 3], m)
        du_pref = rng.normal(0.0, 0.2, m)
        p_c = effectors.cartesian_demand_to_polar(oracle_tau(u + rng.normal(0.0, 0.05, m), x)[0])
        if i % 7 == 0:
            p_c[0] = 0.0  # no demanded direction
        wv = np.diag(rng.uniform(0.5, 10.0, 3))
        if i % 2:  # the cartesian weighting's full matrix (Wv J_h at the demand)
            c, s = math.cos(p_c[1]), math.sin(p_c[1])
            wv = wv @ np.array([[c, -p_c[0] * s, 0.0], [-s, -p_c[0] * c, 0.0], [0.0, 0.0, 1.0]])
        wu = rng.uniform(0.5, 3.0, m)

        def cost(step: np.ndarray) -> float:
            p = oracle_polar(u + step, x)
            residual = p - p_c
            if p_c[0] > DIRECTION_MIN_FORCE_N and p[0] > DIRECTION_MIN_FORCE_N:
                residual[1] = math.remainder(float(residual[1]), 2.0 * math.pi)
            else:
                residual[1] = 0.0
            primary = [math.fsum(wv[r] * residual) for r in range(3)]
            return gamma * math.fsum(np.square(primary)) + math.fsum(np.square(wu * (step - du_pref)))

        got = k["polar_damping_kernel"](u, du, du_pref, wu, x, p_c, wv, gamma, DIRECTION_MIN_FORCE_N, 8)
        assert_line_search(got, [cost(2.0**-j * du) for j in range(9)], cost(np.zeros(m)))
        taken["1" if got == 1.0 else "0" if got == 0.0 else "<1"] += 1
    assert min(taken.values()) >= 20, taken  # every outcome of the search is exercised


@pytest.mark.skipif(not compiled.enabled(), reason="numba not available")
@pytest.mark.parametrize("method", ["pinv", "ca1", "ca2", "ca3"])
def test_allocators_fly_alike_on_both_paths(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A saturating sequence with a stuck tilt from sample 60, the interpreted kernels (what VTOL_NO_NUMBA=1 runs:
    the steps) against the compiled ones (the one call, fcs/allocation/fused.py, until the lock): the two paths are
    not held bit for bit (their libm calls may round apart), but every command within 1e-9 (N, rad) of the other,
    tau_achieved within 1e-9, and the iterations and working sets equal.
    Each path on its own is bit-identical from run to run (same build, same inputs)."""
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
            rows.append((r.u.copy(), r.iterations, r.converged, r.solver_working_set.tolist(),
                         r.position_bound.tolist(), r.rate_bound.tolist(), r.tau_achieved.copy(), r.projected))
        return rows

    compiled_rows = fly()
    assert [(r[0].tobytes(), r[6].tobytes()) for r in fly()] == [(r[0].tobytes(), r[6].tobytes())
                                                                  for r in compiled_rows]  # determinism
    monkeypatch.setattr(kernels, "_loaded", {f.__name__: f for f in kernels._KERNELS})
    monkeypatch.setattr(fused, "load", lambda name: None)  # interpreted: the steps, never the one call
    interpreted_rows = fly()
    for c, p in zip(compiled_rows, interpreted_rows):
        assert np.max(np.abs(c[0] - p[0])) <= 1e-9 and np.max(np.abs(c[6] - p[6])) <= 1e-9
        assert c[1:6] == p[1:6] and c[7] == p[7]


def test_prepare_and_settle_are_their_parts(k: dict) -> None:
    """The fused sample kernels against their parts called one by one, with numpy for the rest: the bounds, flags
    and the command are selections and sums the parts make alike (equal); ``d_tau`` is one subtraction (equal);
    ``tau_linearised`` against numpy's ``tau_model + G (new - u_model)`` within ``REL`` of its terms' magnitudes;
    the attainable scaling within 1e-12 relative (the same kernel, inlined)."""
    for n, u, x, rng in cases(200, seed=8):
        m = 2 * n
        u_min, u_max = -rng.uniform(0.0, 2.0, m), rng.uniform(0.0, 2.0, m)
        step = rng.uniform(0.01, 0.5, m)
        u_cmd = np.clip(u + rng.normal(0.0, 0.1, m), u_min - 0.3, u_max + 0.3)
        lock = np.where(rng.uniform(size=m) < 0.2, rng.normal(size=m), np.nan)
        lock_command = np.where(np.isnan(lock), np.nan, rng.normal(size=m))
        demand = rng.normal(0.0, 5.0, 3)
        bounds, locked = np.empty((5, m)), np.empty(m, dtype=bool)
        effectiveness, taus = np.empty((3, m)), np.empty((2, 3))
        any_locked, scaling = k["prepare_kernel"](u_cmd, lock, u_min, u_max, step, x, demand, bounds, locked,
                                                  effectiveness, taus)
        want_bounds, want_locked = np.empty((5, m)), np.empty(m, dtype=bool)
        assert any_locked == k["sample_kernel"](u_cmd, lock, u_min, u_max, step, want_bounds, want_locked)
        assert np.array_equal(bounds, want_bounds) and np.array_equal(locked, want_locked)
        jacobian, tau_model = np.empty((3, m)), np.empty(3)
        k["linearise_kernel"](bounds[0], x, jacobian, tau_model)
        jacobian[:, locked] = 0.0
        assert np.array_equal(effectiveness, jacobian) and np.array_equal(taus[0], tau_model)
        assert np.array_equal(taus[1], demand - tau_model)
        want_scaling = k["scaling_kernel"](jacobian, bounds[1], bounds[2], demand - tau_model)
        assert scaling == pytest.approx(want_scaling, rel=1e-12, abs=0.0) or scaling == want_scaling

        new_model = np.clip(bounds[0] + rng.normal(0.0, 0.2, m), bounds[3], bounds[4])
        floats, flags = np.empty(m + 6), np.empty((2, m), np.int8)
        k["settle_kernel"](new_model, u_cmd, locked, any_locked, lock_command, u_min, u_max, step, x, bounds[0],
                           effectiveness, tau_model, floats, flags)
        command, pos, rate, tau_out = np.empty(m), np.empty(m, np.int8), np.empty(m, np.int8), np.empty(3)
        k["finish_kernel"](new_model, u_cmd, locked, any_locked, lock_command, u_min, u_max, step, x, command, pos,
                           rate, tau_out)
        assert np.array_equal(floats[:m], command) and np.array_equal(floats[m:m + 3], tau_out)
        assert np.array_equal(flags[0], pos) and np.array_equal(flags[1], rate)
        delta = new_model - bounds[0]
        lin = tau_model + effectiveness @ delta
        size = np.abs(tau_model) + np.abs(effectiveness) @ np.abs(delta)
        assert np.all(np.abs(floats[m + 3:] - lin) <= REL * size + 1e-300)
