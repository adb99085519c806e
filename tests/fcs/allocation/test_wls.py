"""fcs.allocation.wls: the compiled active-set WLS solver against two oracles, its API and its input checks.

Oracles: the numpy reference (fcs.allocation.wls_reference, QCAT's wls_alloc transcribed: the specification),
at gamma <= 1e6 where its double-precision b - A u resolves the answer; and scipy.optimize.lsq_linear(method=
"bvls") on the stacked problem A = [sqrt(gamma) Wv B; Wu], b = [sqrt(gamma) Wv v; Wu u_pref], locked controls
removed beforehand (bvls refuses lb == ub), max_iter 200, status > 0 checked. In double precision bvls's final
free-variable solve cannot resolve directions whose curvature is only Wu^2 while the gradients are ~gamma
(duplicate columns, unreachable demand, gamma >= 1e8): where it disagrees with the solver by more than the
tolerance, bvls's own active set and the solver's are both polished by iterative refinement with gradients
computed exactly (fractions.Fraction), the feasible one with the lower exact cost is certified (KKT signs) and
used as the reference. How often that happens is asserted to stay rare (it never happens on the
non-degenerate families at gamma <= 1e6). Compiled and interpreted runs agree within 1e-9; each repeats its own bits.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from plumbing import compiled
from fcs.allocation import wls
from fcs.allocation.wls import WlsResult, solve_wls
from fcs.allocation.wls_reference import wls_alloc

PATHS = ["compiled", "python"]


def _use_path(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Run the solver on ``path``: the numba-compiled kernel or the same kernel interpreted on lists."""
    if path == "compiled":
        if not compiled.enabled():
            pytest.skip("numba is not installed or is disabled")
        return
    monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    monkeypatch.setattr(wls, "_compiled_kernel", None)
    assert wls.kernel_path() == "python"

U_TOL = 1e-8  # max |u - u_oracle|
COST_TOL = 1e-12  # relative one-sided cost excess over the oracle


@dataclass(frozen=True)
class Problem:
    B: np.ndarray
    v: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    Wv: np.ndarray
    Wu: np.ndarray
    u_pref: np.ndarray
    gamma: float

    def solve(self, u0: np.ndarray | None = None, W0: np.ndarray | None = None, i_max: int = 100,
              solver: Callable[..., WlsResult] = solve_wls) -> WlsResult:
        m = self.B.shape[1]
        return solver(
            self.B, self.v, self.umin, self.umax, Wv=self.Wv, Wu=self.Wu, u_pref=self.u_pref, gamma=self.gamma,
            u0=0.5 * (self.umin + self.umax) if u0 is None else u0,
            W0=np.zeros(m, dtype=np.int8) if W0 is None else W0, i_max=i_max,
        )

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        s = np.sqrt(self.gamma)
        A = np.vstack((s * self.Wv @ self.B, self.Wu))
        b = np.concatenate((s * self.Wv @ self.v, self.Wu @ self.u_pref))
        return A, b

    def cost(self, u: np.ndarray) -> float:
        return float(
            np.sum((self.Wu @ (u - self.u_pref)) ** 2) + self.gamma * np.sum((self.Wv @ (self.B @ u - self.v)) ** 2)
        )


# ------------------------------------------------------------------------------------------------
# problem families (vectorised generation: one draw per quantity for the whole family)
# ------------------------------------------------------------------------------------------------


def _family(
    rng: np.random.Generator,
    count: int,
    m: int,
    *,
    gammas: tuple[float, ...] = (1e6,),
    kind: str = "random",
    k: int = 3,
) -> list[Problem]:
    """``count`` problems (k x m) of realistic scale; ``kind`` adds a degeneracy to every one of them."""
    scale = rng.uniform(0.5, 5.0, size=(count, 1, 1))
    B = rng.normal(size=(count, k, m)) * scale
    lo = rng.uniform(-3.0, 0.0, size=(count, m))
    hi = lo + rng.uniform(0.05, 4.0, size=(count, m))
    u_in = rng.uniform(lo, hi)
    # reachable demands half the time, else a random push that is usually unreachable
    push = rng.normal(size=(count, k)) * rng.choice([2.0, 10.0, 30.0], size=(count, 1))
    reachable = rng.random(count) < 0.5
    wv = rng.uniform(0.5, 10.0, size=(count, k))
    wu = np.where(rng.random((count, 1)) < 0.3, 1.0, rng.uniform(0.5, 2.0, size=(count, m)))
    u_pref = np.where(rng.random((count, 1)) < 0.3, 0.0, rng.uniform(lo, hi))
    gamma = rng.choice(np.array(gammas), size=count)
    col = rng.integers(0, m, size=count)
    pair = np.array([rng.choice(m, size=2, replace=False) for _ in range(count)])
    problems = []
    for i in range(count):
        Bi, loi, hii, wui = B[i].copy(), lo[i].copy(), hi[i].copy(), wu[i].copy()
        if kind == "zero_column":
            Bi[:, col[i]] = 0.0
        elif kind == "duplicate_columns":
            Bi[:, pair[i, 1]] = Bi[:, pair[i, 0]]
            if i % 2 == 0:  # identical fans: equal weights too (half the family)
                wui[pair[i, 1]] = wui[pair[i, 0]]
        elif kind == "locked":
            locked = rng.random(m) < 0.3
            locked[col[i]] = True
            loi[locked] = hii[locked] = u_in[i, locked]
        elif kind != "unreachable" and kind != "random":
            raise AssertionError(kind)
        vi = Bi @ u_in[i]
        if kind == "unreachable":
            vi = vi + rng.normal(size=k) * 5.0 * np.abs(Bi).sum(axis=1).max()
        elif not reachable[i]:
            vi = vi + push[i]
        problems.append(Problem(Bi, vi, loi, hii, np.diag(wv[i]), np.diag(wui), u_pref[i], float(gamma[i])))
    return problems


# ------------------------------------------------------------------------------------------------
# the oracle and its exact-arithmetic polish
# ------------------------------------------------------------------------------------------------


def _bvls(p: Problem) -> tuple[np.ndarray, np.ndarray]:
    """bvls answer with locked controls removed, and its working set (-1/0/+1) in all m controls."""
    A, b = p.stacked()
    locked = p.umin == p.umax
    u = p.umin.copy()
    W = np.where(locked, -1, 0)
    if (~locked).any():
        res = lsq_linear(
            A[:, ~locked], b - A[:, locked] @ p.umin[locked], bounds=(p.umin[~locked], p.umax[~locked]),
            method="bvls", max_iter=200, tol=1e-14,
        )
        assert res.status > 0, f"bvls did not converge (status {res.status})"
        u[~locked] = res.x
        W[~locked] = res.active_mask.astype(int)
    return u, W


def _exact_multiplier_terms(p: Problem, u: np.ndarray) -> np.ndarray:
    """A^T (b - A u) computed exactly in rational arithmetic, rounded once to float."""
    k, m = p.B.shape
    F = Fraction
    B = [[F(x) for x in row] for row in p.B.tolist()]
    Wv = [[F(x) for x in row] for row in p.Wv.tolist()]
    Wu = [[F(x) for x in row] for row in p.Wu.tolist()]
    uu = [F(x) for x in u.tolist()]
    up = [F(x) for x in p.u_pref.tolist()]
    res = [F(p.v[i]) - sum(B[i][j] * uu[j] for j in range(m)) for i in range(k)]
    wres = [sum(Wv[i][l] * res[l] for l in range(k)) for i in range(k)]
    wwres = [sum(Wv[l][i] * wres[l] for l in range(k)) for i in range(k)]
    wdu = [sum(Wu[i][j] * (up[j] - uu[j]) for j in range(m)) for i in range(m)]
    gamma = F(p.gamma)
    return np.array(
        [
            float(gamma * sum(B[l][j] * wwres[l] for l in range(k)) + sum(Wu[i][j] * wdu[i] for i in range(m)))
            for j in range(m)
        ]
    )


def _exact_cost(p: Problem, u: np.ndarray) -> Fraction:
    """||Wu (u - u_pref)||^2 + gamma ||Wv (B u - v)||^2 in rational arithmetic."""
    F = Fraction
    k, m = p.B.shape
    uu = [F(x) for x in u.tolist()]
    res = [sum(F(p.B[i, j]) * uu[j] for j in range(m)) - F(p.v[i]) for i in range(k)]
    wres = [sum(F(p.Wv[i, l]) * res[l] for l in range(k)) for i in range(k)]
    wdu = [sum(F(p.Wu[i, j]) * (uu[j] - F(p.u_pref[j])) for j in range(m)) for i in range(m)]
    return sum(x * x for x in wdu) + F(p.gamma) * sum(x * x for x in wres)


def _polish(p: Problem, u: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Refine ``u`` on the free set of ``W`` by iterative refinement with exactly computed gradients."""
    A, _ = p.stacked()
    H = A.T @ A
    free = np.flatnonzero(W == 0)
    u = u.copy()
    for _ in range(10):
        if free.size == 0:
            break
        step = np.linalg.solve(H[np.ix_(free, free)], _exact_multiplier_terms(p, u)[free])
        u[free] += step
        if np.all(np.abs(step) <= 1e-16 * np.maximum(1.0, np.abs(u[free]))):
            break
    return u


def _certified_reference(p: Problem, candidates: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The best of the candidate active sets, each polished, by exact cost; certified as a KKT point.

    Used only where bvls and the solver disagree: then bvls's own active set and the solver's are both
    polished to full precision, and the feasible one with the lower exact cost is the reference (where
    bvls's active set is wrong, its polished point leaves the box or costs more).
    """
    best: tuple[Fraction, np.ndarray, np.ndarray] | None = None
    for u, W in candidates:
        q = _polish(p, u, W)
        if np.all(q >= p.umin) and np.all(q <= p.umax):
            J = _exact_cost(p, q)
            if best is None or J < best[0]:
                best = (J, q, W)
    assert best is not None, "no candidate active set gives a feasible point"
    _, q, W = best
    # KKT signs, to the resolution of a double-precision point: rounding u moves A^T d by ~eps |A^T A| |u|
    A, _ = p.stacked()
    resolution = 8 * np.finfo(float).eps * (np.abs(A).T @ (np.abs(A) @ np.abs(q)))
    bounded = (W != 0) & (p.umin != p.umax)
    lam = W * _exact_multiplier_terms(p, q)
    assert np.all(lam[bounded] >= -resolution[bounded]), "reference violates the KKT sign conditions"
    return q


def _check_against_oracle(problems: list[Problem]) -> int:
    """Assert agreement for every problem; return how many needed the certified reference."""
    referred = 0
    for n, p in enumerate(problems):
        result = p.solve()
        assert result.converged, f"problem {n}: not converged in {result.iterations} iterations"
        assert np.all(result.u >= p.umin) and np.all(result.u <= p.umax), f"problem {n}: bound exceeded"
        assert np.all(np.isfinite(result.u))
        u_bvls, W_bvls = _bvls(p)
        J, J_bvls = p.cost(result.u), p.cost(u_bvls)
        assert (J - J_bvls) / max(J_bvls, np.finfo(float).tiny) <= COST_TOL, f"problem {n}: cost {J} > {J_bvls}"
        error = np.max(np.abs(result.u - u_bvls))
        if error > U_TOL:
            referred += 1
            reference = _certified_reference(p, [(u_bvls, W_bvls), (result.u, result.working_set)])
            error = np.max(np.abs(result.u - reference))
        assert error <= U_TOL, f"problem {n} (gamma {p.gamma:g}): |u - u_oracle| = {error:.3g}"
    return referred


# ------------------------------------------------------------------------------------------------
# agreement with the oracle: 2 x 700 random + 2 x 4 x 5 x 16 degenerate = 2040 problems
# ------------------------------------------------------------------------------------------------

GAMMAS = (1e2, 1e4, 1e6, 1e8, 1e10)


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("m", [4, 12])
def test_random_problems_agree_with_bvls(m: int, path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    rng = np.random.default_rng(20240 + m)
    problems = _family(rng, 630, m) + _family(rng, 70, m, gammas=GAMMAS)
    polished = _check_against_oracle(problems)
    assert polished <= len(problems) // 100  # bvls itself is fine on non-degenerate problems


@pytest.mark.parametrize("kind", ["zero_column", "duplicate_columns", "locked", "unreachable"])
@pytest.mark.parametrize("m", [4, 12])
@pytest.mark.parametrize("path", PATHS)
def test_degenerate_problems_agree_with_bvls(kind: str, m: int, path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    seed = {"zero_column": 1, "duplicate_columns": 2, "locked": 3, "unreachable": 4}[kind]
    rng = np.random.default_rng(1000 * seed + m)
    problems = [p for gamma in GAMMAS for p in _family(rng, 16, m, gammas=(gamma,), kind=kind)]
    polished = _check_against_oracle(problems)
    assert polished <= len(problems) // 4


@pytest.mark.parametrize("path", PATHS)
def test_eight_controls_agree_with_bvls(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)  # k = 3, m = 8: dual sub-problems with 4..8 columns
    rng = np.random.default_rng(808)
    assert _check_against_oracle(_family(rng, 250, 8) + _family(rng, 50, 8, gammas=GAMMAS)) == 0


def _degenerate_mix(rng: np.random.Generator, m: int, per_case: int) -> list[Problem]:
    kinds = ("zero_column", "duplicate_columns", "locked", "unreachable")
    return [p for kind in kinds for gamma in GAMMAS for p in _family(rng, per_case, m, gammas=(gamma,), kind=kind)]


def test_compiled_and_python_paths_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    # one source, two executions: held to a tolerance, not to each other's bits (a compiler may contract or
    # reorder floating-point operations); each path repeats its own bits (the determinism tests below)
    _use_path("compiled", monkeypatch)
    rng = np.random.default_rng(505)
    problems = _family(rng, 300, 4) + _family(rng, 100, 6, gammas=GAMMAS) + _degenerate_mix(rng, 4, 3)
    problems += _degenerate_mix(rng, 12, 2)
    warm = [(0.5 * (p.umin + p.umax) + 0.3, rng.integers(-1, 2, p.umin.size).astype(np.int8)) for p in problems]
    fast = [p.solve() for p in problems] + [p.solve(u0, W0, i_max=3) for p, (u0, W0) in zip(problems, warm)]
    _use_path("python", monkeypatch)
    slow = [p.solve() for p in problems] + [p.solve(u0, W0, i_max=3) for p, (u0, W0) in zip(problems, warm)]
    same_set = 0
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a.u, b.u, rtol=0.0, atol=1e-9)
        assert abs(a.iterations - b.iterations) <= 1
        same_set += bool(np.array_equal(a.working_set, b.working_set))
    assert same_set >= 0.99 * len(fast)
    assert sum(not r.converged for r in fast) >= 10  # the i_max = 3 warm starts stop early too


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.flags.writeable = False
    return a


def test_one_read_only_specialisation_serves_writeable_and_read_only_inputs_alike(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled kernel is specialised once, with read-only inputs (docs/decisions/solver.md
    SOL-7): writeable inputs (converted by numba), read-only ones and a mix give the same
    bytes, and no call adds a specialisation."""
    _use_path("compiled", monkeypatch)
    from numba.core import types

    kernel = wls._kernel()
    (signature,) = kernel.signatures
    assert all(not t.mutable for t in signature[:9] if isinstance(t, types.Array))  # the nine array inputs
    rng = np.random.default_rng(77)
    problems = _family(rng, 60, 4) + _family(rng, 20, 12, gammas=GAMMAS) + _degenerate_mix(rng, 4, 2)
    for p in problems:
        assert p.B.flags.writeable and p.umin.flags.writeable
        frozen = Problem(*(_read_only(getattr(p, f)) for f in ("B", "v", "umin", "umax", "Wv", "Wu", "u_pref")),
                         gamma=p.gamma)
        mixed = Problem(_read_only(p.B), p.v, _read_only(p.umin), p.umax, _read_only(p.Wv), p.Wu, p.u_pref, p.gamma)
        results = [q.solve() for q in (p, frozen, mixed)]
        for r in results[1:]:
            assert r.u.tobytes() == results[0].u.tobytes()
            assert r.working_set.tobytes() == results[0].working_set.tobytes()
            assert (r.iterations, r.converged) == (results[0].iterations, results[0].converged)
    assert len(kernel.signatures) == 1


def test_rank_deficient_sub_problems_are_refined_and_agree_with_bvls(monkeypatch: pytest.MonkeyPatch) -> None:
    # sub-problems that need refinement (duplicate / zero columns at large gamma, nearly parallel columns)
    # take the refinement branch; the answer must still be the optimum (pure path: the factor is observable)
    _use_path("python", monkeypatch)
    conds: list[float] = []
    factor = wls._factor

    def spy(A: list[float], n: int) -> float:
        cond = factor(A, n)
        conds.append(cond)
        return cond

    monkeypatch.setattr(wls, "_factor", spy)
    rng = np.random.default_rng(606)
    _check_against_oracle(_degenerate_mix(rng, 4, 8))
    refined = sum(c > wls._COND_REFINE for c in conds)
    assert refined >= 10 and len(conds) - refined >= 10


def test_a_full_control_weighting_is_refused() -> None:
    # flight's Wu is diagonal (fcs/config.py: one weight per thrust and per tilt control); a full one has no path
    p = _family(np.random.default_rng(99), 1, 4)[0]
    full = p.Wu + 0.2 * np.random.default_rng(1).normal(size=(4, 4))
    with pytest.raises(ValueError, match="Wu must be diagonal"):
        solve_wls(p.B, p.v, p.umin, p.umax, Wv=p.Wv, Wu=full, u_pref=p.u_pref, gamma=p.gamma, u0=p.umin,
                  W0=np.zeros(4, np.int8), i_max=10)


@pytest.mark.parametrize("path", PATHS)
def test_a_full_virtual_control_weighting_agrees_with_bvls(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    rng = np.random.default_rng(98)
    problems = [Problem(p.B, p.v, p.umin, p.umax, p.Wv + 0.5 * rng.normal(size=(3, 3)), p.Wu, p.u_pref, p.gamma)
                for p in _family(rng, 60, 4) + _family(rng, 60, 12)]
    assert _check_against_oracle(problems) <= 1


def test_the_oracle_check_can_fail() -> None:
    # a wrong answer (the unconstrained optimum clipped) must be caught by the same comparison
    p = _family(np.random.default_rng(5), 1, 4, kind="unreachable")[0]
    A, b = p.stacked()
    clipped = np.clip(np.linalg.lstsq(A, b, rcond=None)[0], p.umin, p.umax)
    assert np.max(np.abs(clipped - _bvls(p)[0])) > U_TOL


# ------------------------------------------------------------------------------------------------
# the reference solver (the specification): itself against bvls, and the compiled solver against it
# ------------------------------------------------------------------------------------------------

REF_GAMMAS = (1e2, 1e4, 1e6)  # where the reference's b - A u resolves the answer (module docstring there)
REF_TOL = {"random": 1e-9, "locked": 1e-9, "unreachable": 1e-9, "zero_column": 1e-8, "duplicate_columns": 1e-6}
"""max |u - u_reference| at gamma <= 1e6 (paper scale): duplicate columns leave the reference about
sqrt(gamma) |B| / Wu times the rounding of b - A u in the direction only Wu decides (measured: 1.4e-7 at 1e6)."""


def test_the_reference_agrees_with_bvls() -> None:
    rng = np.random.default_rng(4040)
    problems = [p for m in (4, 12) for gamma in REF_GAMMAS for p in _family(rng, 40, m, gammas=(gamma,))]
    for n, p in enumerate(problems):
        r = p.solve(solver=wls_alloc)
        assert r.converged and np.all(r.u >= p.umin) and np.all(r.u <= p.umax), n
        assert np.max(np.abs(r.u - _bvls(p)[0])) <= 1e-8, n


@pytest.mark.parametrize("kind", sorted(REF_TOL))
@pytest.mark.parametrize("m", [4, 12])  # the paper vehicle's 2 fans, the six-fan vehicle
def test_the_solver_follows_the_reference(kind: str, m: int) -> None:
    rng = np.random.default_rng(50 * m + sorted(REF_TOL).index(kind))
    problems = [p for gamma in REF_GAMMAS for p in _family(rng, 60, m, gammas=(gamma,), kind=kind)]
    same_path = 0
    for n, p in enumerate(problems):
        ours, ref = p.solve(), p.solve(solver=wls_alloc)
        assert ours.converged and ref.converged, n
        assert np.max(np.abs(ours.u - ref.u)) <= REF_TOL[kind], f"problem {n} (gamma {p.gamma:g})"
        same_path += np.array_equal(ours.working_set, ref.working_set) and ours.iterations == ref.iterations
    assert same_path >= 0.98 * len(problems)  # QCAT's path: the same working sets, iteration by iteration


def test_the_solver_follows_the_reference_from_warm_starts_in_moving_bounds() -> None:
    # the allocators' case: each sample's bounds are a rate box around the last answer, shifted, within the
    # position box; the warm start (last u and W) must be projected, and both solvers do it
    rng = np.random.default_rng(4242)
    compared = 0
    for trial in range(40):
        p = _family(rng, 1, 4 if trial % 2 else 12, gammas=REF_GAMMAS, kind=("random", "locked")[trial % 4 == 0])[0]
        m = p.umin.size
        u, W = 0.5 * (p.umin + p.umax), np.zeros(m, dtype=np.int8)
        rate = rng.uniform(0.05, 1.0, size=m)
        for _ in range(10):
            shift = rng.uniform(-1.0, 1.0, size=m) * rate
            lo = np.minimum(np.maximum(p.umin, u - rate + shift), p.umax)
            hi = np.maximum(np.minimum(p.umax, u + rate + shift), lo)
            q = Problem(p.B, p.v + rng.normal(size=3) * 0.5, lo, hi, p.Wv, p.Wu, p.u_pref, p.gamma)
            ours, ref = q.solve(u, W), q.solve(u, W, solver=wls_alloc)
            assert ours.converged and ref.converged
            assert np.all(ours.u >= lo) and np.all(ours.u <= hi)
            assert np.max(np.abs(ours.u - ref.u)) <= 1e-9
            compared += ours.iterations == ref.iterations
            u, W = ours.u, ours.working_set
    assert compared >= 0.98 * 400


def test_the_reference_stops_at_i_max_inside_the_bounds() -> None:
    p = _hard_problem()
    full = p.solve(solver=wls_alloc)
    assert full.converged
    for i_max in range(0, full.iterations):
        r, ours = p.solve(i_max=i_max, solver=wls_alloc), p.solve(i_max=i_max)
        assert not r.converged and r.iterations == i_max and np.all(r.u >= p.umin) and np.all(r.u <= p.umax)
        np.testing.assert_array_equal(r.working_set, ours.working_set)  # the same path, step by step
        assert np.max(np.abs(r.u - ours.u)) <= 1e-9


def test_identical_co_located_fans_follow_the_reference_in_fewer_iterations() -> None:
    # six_fan.toml at 100 Hz (written here independently): 2 identical canard fans at +1.2 m, 4 identical wing
    # fans at -0.6 m, so G_u has duplicate columns and, at hover, its thrust columns span only F_Z-M
    x_m = np.array([1.2, 1.2, -0.6, -0.6, -0.6, -0.6])
    u_min = np.r_[np.zeros(6), np.radians([-30.0, -30.0, 0.0, 0.0, 0.0, 0.0])]
    u_max = np.r_[np.full(6, 3.5), np.full(6, np.radians(100.0))]
    rate = np.r_[np.full(6, 4.0), np.full(6, np.radians(30.0))]
    u_hover = np.r_[np.full(6, 9.81 / 6), np.full(6, np.pi / 2)]
    thrust, s, c = u_hover[:6], np.sin(u_hover[6:]), np.cos(u_hover[6:])
    B = np.array([np.r_[c, -thrust * s], np.r_[-s, -thrust * c], np.r_[x_m * s, x_m * thrust * c]])
    kw = dict(Wv=np.diag([1.0, 2.0, 10.0]), Wu=np.eye(12), u_pref=u_hover, gamma=1e6)
    u, W = u_hover.copy(), np.zeros(12, dtype=np.int8)
    its, ref_its, saturated = [], [], 0
    for i in range(600):
        t = 0.01 * i
        v = np.array([2.8 * np.sin(2.0 * t), np.sin(1.2 * t), 0.8 * np.sin(1.9 * t)]) + B @ u_hover
        lo, hi = np.maximum(u_min, u - 0.01 * rate), np.minimum(u_max, u + 0.01 * rate)
        ours = solve_wls(B, v, lo, hi, u0=u, W0=W, i_max=10, **kw)
        ref = wls_alloc(B, v, lo, hi, u0=u, W0=W, i_max=100, **kw)
        assert ours.converged and ref.converged
        assert np.max(np.abs(ours.u - ref.u)) <= 1e-6
        for group in ((0, 1), (2, 3, 4, 5), (6, 7), (8, 9, 10, 11)):  # identical fans stay bit-identical
            assert np.ptp(ours.u[list(group)]) == 0.0
        its.append(ours.iterations)
        ref_its.append(ref.iterations)
        saturated += bool(ours.working_set.any())
        u, W = ours.u, ours.working_set
    assert saturated >= 60
    assert np.all(np.array(its) <= np.array(ref_its)) and sum(its) < sum(ref_its)  # ties join and leave W together


# ------------------------------------------------------------------------------------------------
# determinism: the same inputs give the same bits, here and in a fresh process
# ------------------------------------------------------------------------------------------------

_DIGEST = """
import sys
sys.path.insert(0, {tests!r})
from test_wls import _digest
print(_digest())
"""


def _digest() -> str:
    """SHA-256 over the bytes of a seeded set of solves (degenerate families and warm starts included)."""
    rng = np.random.default_rng(2718)
    problems = _family(rng, 100, 4, gammas=GAMMAS) + _family(rng, 60, 12, gammas=GAMMAS) + _degenerate_mix(rng, 4, 2)
    digest = hashlib.sha256()
    for p in problems:
        for r in (p.solve(), p.solve(p.umax, np.ones(p.umin.size, np.int8), i_max=3)):
            digest.update(r.u.tobytes() + r.working_set.tobytes() + bytes([r.iterations, r.converged]))
    return digest.hexdigest()


@pytest.mark.parametrize("path", PATHS)
def test_the_same_inputs_give_the_same_bits_in_a_fresh_process(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    here = _digest()
    assert _digest() == here
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    done = subprocess.run([sys.executable, "-c", _DIGEST.format(tests=str(Path(__file__).parent))], env=env,
                          capture_output=True, text=True, timeout=600, check=True)
    assert done.stdout.strip() == here, done.stderr


# ------------------------------------------------------------------------------------------------
# small cases with numbers worked by hand
# ------------------------------------------------------------------------------------------------


def _one_dimensional(v: float, umin: float, umax: float, **kw: float) -> WlsResult:
    return solve_wls(
        np.array([[1.0]]), np.array([v]), np.array([umin]), np.array([umax]), Wv=np.eye(1), Wu=np.eye(1),
        u_pref=np.array([0.0]), gamma=kw.get("gamma", 1e6), u0=np.array([0.0]), W0=np.array([0]), i_max=10,
    )


def test_scalar_problem_numbers_and_working_set_signs() -> None:
    # min u^2 + gamma (u - v)^2  ->  u = gamma v / (1 + gamma)
    r = _one_dimensional(0.5, -1.0, 1.0, gamma=3.0)
    assert r.u[0] == pytest.approx(0.375, abs=1e-15) and r.working_set.tolist() == [0] and r.converged
    r = _one_dimensional(2.0, -1.0, 1.0)
    assert r.u[0] == 1.0 and r.working_set.tolist() == [1]
    r = _one_dimensional(-2.0, -1.0, 1.0)
    assert r.u[0] == -1.0 and r.working_set.tolist() == [-1]
    assert r.iterations == 2  # QCAT counting: the blocked step, then the optimality check


def test_already_optimal_warm_start_takes_one_iteration() -> None:
    p = _family(np.random.default_rng(3), 1, 4, kind="unreachable")[0]
    first = p.solve()
    again = p.solve(first.u, first.working_set)
    assert again.iterations == 1 and again.converged
    np.testing.assert_array_equal(again.working_set, first.working_set)
    assert np.max(np.abs(again.u - first.u)) <= 1e-12


def test_two_controls_with_priorities_follow_the_weights() -> None:
    # two equal actuators for one demand, one capped: the other one takes the rest
    B = np.array([[1.0, 1.0]])
    r = solve_wls(
        B, np.array([3.0]), np.array([0.0, 0.0]), np.array([1.0, 5.0]), Wv=np.eye(1), Wu=np.eye(2),
        u_pref=np.zeros(2), gamma=1e8, u0=np.zeros(2), W0=np.zeros(2, dtype=np.int8), i_max=10,
    )
    assert r.working_set.tolist() == [1, 0]
    assert r.u[0] == 1.0
    assert r.u[1] == pytest.approx(2.0 * 1e8 / (1.0 + 1e8), rel=1e-14)  # min u2^2 + gamma (1 + u2 - 3)^2


def test_zero_effectiveness_returns_the_preferred_controls_clipped() -> None:
    m = 12
    u_pref = np.linspace(-2.0, 2.0, m)
    r = solve_wls(
        np.zeros((3, m)), np.array([1.0, -2.0, 3.0]), -np.ones(m), np.ones(m), Wv=np.eye(3), Wu=np.eye(m),
        u_pref=u_pref, gamma=1e10, u0=np.zeros(m), W0=np.zeros(m, dtype=np.int8), i_max=100,
    )
    assert r.converged
    np.testing.assert_array_equal(r.u, np.clip(u_pref, -1.0, 1.0))


def test_all_controls_locked() -> None:
    m = 4
    value = np.array([1.0, 2.0, 0.5, -0.5])
    r = solve_wls(
        np.ones((3, m)), np.array([1.0, 2.0, 3.0]), value, value, Wv=np.eye(3), Wu=np.eye(m), u_pref=np.zeros(m),
        gamma=1e6, u0=np.zeros(m), W0=np.array([1, 0, 0, -1]), i_max=10,
    )
    np.testing.assert_array_equal(r.u, value)
    assert r.converged and r.iterations == 1
    # B u = 3 on every row >= v, and u_pref = 0 < u for most: the cost wants every control smaller, except
    # the last one whose pull towards u_pref = 0 (+0.5) is far weaker than gamma * (sum of residuals = -3)
    assert r.working_set.tolist() == [-1, -1, -1, -1]


def test_locked_control_reported_on_the_side_it_is_pushed() -> None:
    B = np.array([[1.0, 1.0]])
    lo, hi = np.array([0.0, 0.5]), np.array([10.0, 0.5])
    kw = dict(Wv=np.eye(1), Wu=np.eye(2), u_pref=np.zeros(2), gamma=1.0, u0=np.zeros(2), i_max=10)
    up = solve_wls(B, np.array([5.0]), lo, hi, W0=np.array([-1, -1]), **kw)  # wants more of control 1
    down = solve_wls(B, np.array([-5.0]), lo, hi, W0=np.array([0, 1]), **kw)  # wants less
    assert up.working_set[1] == 1 and down.working_set[1] == -1
    assert up.u[1] == 0.5 and down.u[1] == 0.5


def test_result_is_frozen_and_does_not_alias_inputs() -> None:
    p = _family(np.random.default_rng(11), 1, 4)[0]
    u0 = 0.5 * (p.umin + p.umax)
    W0 = np.zeros(4, dtype=np.int8)
    snapshot = [x.copy() for x in (p.B, p.v, p.umin, p.umax, p.Wv, p.Wu, p.u_pref, u0, W0)]
    r = p.solve(u0, W0)
    for before, after in zip(snapshot, (p.B, p.v, p.umin, p.umax, p.Wv, p.Wu, p.u_pref, u0, W0)):
        np.testing.assert_array_equal(before, after)  # inputs never modified
    assert r.working_set.dtype == np.int8 and r.u.dtype == np.float64
    assert not np.shares_memory(r.u, u0) and not np.shares_memory(r.working_set, W0)
    with pytest.raises(AttributeError):
        r.iterations = 3  # type: ignore[misc]


# ------------------------------------------------------------------------------------------------
# the iteration budget
# ------------------------------------------------------------------------------------------------


def _hard_problem() -> Problem:
    """A cold start that needs several iterations (many bounds become active)."""
    for p in _family(np.random.default_rng(17), 50, 12, kind="unreachable"):
        if p.solve().iterations >= 5:
            return p
    raise AssertionError("no problem needing >= 5 iterations found")


def test_iteration_limit_returns_a_feasible_unconverged_iterate() -> None:
    p = _hard_problem()
    full = p.solve()
    for i_max in range(1, full.iterations):
        r = p.solve(i_max=i_max)
        assert not r.converged and r.iterations == i_max
        assert np.all(r.u >= p.umin) and np.all(r.u <= p.umax)
        assert set(r.working_set.tolist()) <= {-1, 0, 1}
        on_lower, on_upper = r.working_set == -1, r.working_set == 1
        np.testing.assert_array_equal(r.u[on_lower], p.umin[on_lower])
        np.testing.assert_array_equal(r.u[on_upper], p.umax[on_upper])
        assert p.cost(r.u) >= p.cost(full.u) * (1 - 1e-12)
    assert p.solve(i_max=full.iterations).converged


@pytest.mark.parametrize("path", PATHS)
def test_one_iteration_is_qcats_step_from_the_projected_warm_start(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # warm start partly outside the box: iteration 1 solves the free least-squares problem from the projected
    # point and, the solution being infeasible, moves to the largest feasible step with the blocker on its bound
    _use_path(path, monkeypatch)
    rng = np.random.default_rng(31)
    checked = 0
    for p in _family(rng, 40, 4, kind="unreachable"):
        u0 = np.array([p.umin[0] - 1.0, p.umax[1] + 2.0, p.umin[2] + 0.3 * (p.umax[2] - p.umin[2]), p.umax[3] + 0.5])
        start = np.clip(u0, p.umin, p.umax)
        A, b = p.stacked()
        target = np.linalg.lstsq(A, b, rcond=None)[0]  # the all-free sub-problem
        if np.all((target >= p.umin) & (target <= p.umax)):
            continue
        step = target - start
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, (p.umin - start) / step, np.where(step > 0, (p.umax - start) / step, np.inf))
        alpha = room.min()
        expected = np.clip(start + alpha * step, p.umin, p.umax)
        r = p.solve(u0, np.zeros(4, dtype=np.int8), i_max=1)
        assert r.iterations == 1 and not r.converged
        blocked = np.flatnonzero(r.working_set)
        assert blocked.tolist() == np.flatnonzero(room == alpha).tolist()  # exact ties join W together
        for j in blocked:
            assert r.u[j] == (p.umin[j] if r.working_set[j] < 0 else p.umax[j])
        assert np.max(np.abs(r.u - expected)) <= 1e-9
        checked += 1
    assert checked >= 10


def test_identical_actuators_enter_and_leave_the_working_set_together() -> None:
    # four identical columns (identical fans): they saturate at the same step and are released together
    B = np.array([[1.0, 1.0, 1.0, 1.0, 0.0], [0.5, 0.5, 0.5, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0, 1.0]])
    lo, hi = np.full(5, -1.0), np.full(5, 1.0)
    kw = dict(Wv=np.eye(3), Wu=np.eye(5), u_pref=np.zeros(5), gamma=1e6, i_max=10)
    up = solve_wls(B, np.array([10.0, 2.0, 0.5]), lo, hi, u0=np.zeros(5), W0=np.zeros(5, dtype=np.int8), **kw)
    assert up.working_set.tolist()[:4] == [1, 1, 1, 1] and up.iterations == 2  # one blocked step, one check
    down = solve_wls(B, np.array([0.0, 0.2, 0.5]), lo, hi, u0=up.u, W0=up.working_set, **kw)
    assert down.working_set.tolist()[:4] == [0, 0, 0, 0] and down.iterations == 2  # released together
    assert down.converged and np.ptp(down.u[:4]) == 0.0


@pytest.mark.parametrize("path", PATHS)
def test_a_zero_multiplier_on_a_bound_does_not_make_the_solver_cycle(
    path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the unconstrained optimum sits exactly on a bound: that bound's multiplier is zero, its computed value
    # rounding noise of either sign; freeing it on noise and re-adding it must not repeat until i_max
    _use_path(path, monkeypatch)
    worst = 0
    for m in (4, 12):
        for gamma in (1e6, 1e10):
            for seed in range(300):
                rng = np.random.default_rng(seed)
                B = rng.normal(size=(3, m)) * rng.uniform(0.5, 5.0)
                lo, hi = rng.uniform(-2.0, -0.5, m), rng.uniform(0.5, 2.0, m)
                u_star = rng.uniform(lo, hi)
                j = rng.integers(m)
                u_star[j] = hi[j]
                W0 = np.zeros(m, dtype=np.int8)
                W0[j] = 1
                r = solve_wls(
                    B, B @ u_star, lo, hi, Wv=np.diag([1.0, 2.0, 10.0]), Wu=np.eye(m), u_pref=u_star,
                    gamma=gamma, u0=u_star, W0=W0, i_max=20,
                )
                assert r.converged and np.max(np.abs(r.u - u_star)) <= 1e-9
                worst = max(worst, r.iterations)
    assert worst <= 3


def test_a_noise_multiplier_is_pinned_instead_of_cycling(monkeypatch: pytest.MonkeyPatch) -> None:
    # White-box (interpreted path): rounding noise that makes a bound's multiplier negative while its sub-problem
    # step points out of the box is rare, so emulate it deterministically: after every sub-problem the scaled
    # residual y, which the multipliers are formed from, is nudged so that control 0's multiplier reads -1e-9
    # (the sub-problem's answer untouched). Control 0 is freed, blocked at once by the same bound (zero step),
    # and pinned there; without the pin it would repeat that until i_max.
    _use_path("python", monkeypatch)
    real = wls._sub_problem

    def noisy(k, m, G, S, c, pref, wu, u, W, F, n, u_opt, y, A, x, h):  # type: ignore[no-untyped-def]
        real(k, m, G, S, c, pref, wu, u, W, F, n, u_opt, y, A, x, h)
        if W[0] != 0:
            grad = wu[0] * wu[0] * (pref[0] - u_opt[0]) + sum(G[a * m] * y[a] for a in range(k))
            shift = (-1e-9 * W[0] - grad) / sum(G[a * m] ** 2 for a in range(k))
            for a in range(k):
                y[a] += shift * G[a * m]

    monkeypatch.setattr(wls, "_sub_problem", noisy)
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(20):
        B = rng.normal(size=(3, 4))
        u_star = rng.uniform(-0.5, 0.5, 4)
        u_star[0] = 1.2  # the unconstrained optimum lies beyond control 0's upper bound
        kw = dict(Wv=np.eye(3), Wu=np.eye(4), u_pref=u_star, gamma=1e6, i_max=20)
        r = solve_wls(B, B @ u_star, -np.ones(4), np.ones(4), u0=np.clip(u_star, -1, 1), W0=np.array([1, 0, 0, 0]),
                      **kw)
        assert r.converged and r.iterations < 20 and r.working_set[0] == 1
        checked += r.iterations >= 3  # freed once, blocked at a zero step, then the check
    assert checked >= 10


@pytest.mark.parametrize("path", PATHS)
def test_re_solving_from_the_optimum_takes_one_iteration(path: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _use_path(path, monkeypatch)
    rng = np.random.default_rng(77)
    problems = _family(rng, 150, 4, gammas=GAMMAS) + _family(rng, 150, 12, gammas=GAMMAS)
    problems += _degenerate_mix(rng, 4, 3) + _degenerate_mix(rng, 12, 3)
    for p in problems:
        first = p.solve()
        again = p.solve(first.u, first.working_set)
        assert again.converged and again.iterations == 1
        assert np.max(np.abs(again.u - first.u)) <= 1e-10


def test_zero_iterations_return_the_projected_warm_start() -> None:
    p = _family(np.random.default_rng(23), 1, 4)[0]
    u0 = np.array([p.umin[0] - 1.0, p.umax[1] + 1.0, 0.5 * (p.umin[2] + p.umax[2]), p.umin[3] + 0.01])
    W0 = np.array([0, 0, 1, -1], dtype=np.int8)
    r = p.solve(u0, W0, i_max=0)
    assert r.iterations == 0 and not r.converged
    np.testing.assert_array_equal(r.u, [p.umin[0], p.umax[1], p.umax[2], p.umin[3]])
    np.testing.assert_array_equal(r.working_set, W0)


# ------------------------------------------------------------------------------------------------
# invalid input: a clear ValueError, nothing changed
# ------------------------------------------------------------------------------------------------


def _valid_kwargs() -> dict[str, object]:
    m = 4
    return dict(
        B=np.arange(12.0).reshape(3, 4) / 10.0, v=np.array([0.1, -0.2, 0.3]), umin=-np.ones(m), umax=np.ones(m),
        Wv=np.diag([1.0, 2.0, 10.0]), Wu=np.eye(m), u_pref=np.zeros(m), gamma=1e6, u0=np.zeros(m),
        W0=np.zeros(m, dtype=np.int8), i_max=10,
    )


def _with(**changes: object) -> dict[str, object]:
    kwargs = _valid_kwargs()
    kwargs.update(changes)
    return kwargs


NAN_B = np.arange(12.0).reshape(3, 4)
NAN_B[1, 2] = np.nan

INVALID = {
    "B not 2-D": (_with(B=np.ones(4)), "B must be a non-empty"),
    "v shape": (_with(v=np.ones(4)), "v has the wrong shape"),
    "umin shape": (_with(umin=-np.ones(3)), "umin has the wrong shape"),
    "Wv shape": (_with(Wv=np.eye(4)), "Wv has the wrong shape"),
    "Wu shape": (_with(Wu=np.eye(3)), "Wu has the wrong shape"),
    "W0 shape": (_with(W0=np.zeros(5, dtype=np.int8)), "W0 must have shape"),
    "umin > umax": (_with(umin=np.array([-1.0, 2.0, -1.0, -1.0])), "umin must be <= umax"),
    "nan in B": (_with(B=NAN_B), "B must be finite"),
    "inf in v": (_with(v=np.array([0.0, np.inf, 0.0])), "v must be finite"),
    "nan bound": (_with(umax=np.array([1.0, np.nan, 1.0, 1.0])), "umax must be finite"),
    "inf bound": (_with(umin=np.array([-np.inf, -1.0, -1.0, -1.0])), "umin must be finite"),
    "nan u0": (_with(u0=np.array([0.0, 0.0, np.nan, 0.0])), "u0 must be finite"),
    "nan Wu": (_with(Wu=np.diag([1.0, np.nan, 1.0, 1.0])), "Wu must be finite"),
    "gamma zero": (_with(gamma=0.0), "gamma must be"),
    "gamma negative": (_with(gamma=-1e6), "gamma must be"),
    "gamma nan": (_with(gamma=float("nan")), "gamma must be"),
    "gamma inf": (_with(gamma=float("inf")), "gamma must be a finite"),
    "i_max negative": (_with(i_max=-1), "i_max must be"),
    "i_max float": (_with(i_max=2.5), "i_max must be"),
    "W0 entry 2": (_with(W0=np.array([0, 2, 0, 0])), "W0 must have .* entries -1, 0, \\+1"),
    "W0 fractional": (_with(W0=np.array([0.0, 0.5, 0.0, 0.0])), "W0 must have .* entries -1, 0, \\+1"),
    "W0 booleans": (_with(W0=np.array([True, False, False, False])), "W0 must have"),
    "Wu zero diagonal": (_with(Wu=np.diag([1.0, 0.0, 1.0, 1.0])), "positive diagonal"),
    "Wu full": (_with(Wu=np.ones((4, 4))), "Wu must be diagonal"),
    "B strings": (_with(B=[["a"] * 4] * 3), "B must be a real array"),
    "gamma string": (_with(gamma="1e6"), "gamma must be"),
    "i_max bool": (_with(i_max=True), "i_max must be"),
}


@pytest.mark.parametrize("case", sorted(INVALID))
def test_invalid_input_raises_a_clear_error_and_changes_nothing(case: str) -> None:
    kwargs, message = INVALID[case]
    before = {name: np.array(value, copy=True) for name, value in kwargs.items() if isinstance(value, np.ndarray)}
    with pytest.raises(ValueError, match=message):
        solve_wls(**kwargs)  # type: ignore[arg-type]
    for name, value in before.items():
        np.testing.assert_array_equal(kwargs[name], value)


def test_the_valid_baseline_of_the_invalid_cases_solves() -> None:
    r = solve_wls(**_valid_kwargs())  # type: ignore[arg-type]
    assert r.converged


def test_lists_are_accepted_like_arrays() -> None:
    kwargs = {
        name: (value.tolist() if isinstance(value, np.ndarray) else value) for name, value in _valid_kwargs().items()
    }
    a = solve_wls(**kwargs)  # type: ignore[arg-type]
    b = solve_wls(**_valid_kwargs())  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.u, b.u)
