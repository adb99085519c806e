"""CA2: polar incremental allocation on the Jacobian of tau (section 4, Fig. 11).

Per sample, around the previous model position ``u0``:

1. incremental limits (eqs 51-54, base class);
2. ``G_u = dg/du`` at ``u0`` (eq 67 generalised; analytic, or central finite differences when
   ``ca2_jacobian = "finite_difference"``);
3. the demand increment ``d_tau = tau_c - g(u0)``: equal to the paper's ``tau_c(k) - tau_c(k-1)`` whenever the
   previous demand was met, and carrying no accumulated error when it was not;
4. the §4.6 complementary filter with ``u_abs = polar(B^+ tau_c)`` (CA1's unconstrained solution, eqs 28-31),
   where ``[allocation] complementary_filter`` puts it:

   - ``"before_wls"`` (configs/fcs.toml): it blends the WLS's preferred increment,
     ``u_cp = delta (u0 + G_u^+ d_tau) + (1 - delta) u_abs`` (eqs 68-69), ``du_pref = u_cp - u0``; the WLS answer
     is then used as it is, so the limits and the priorities hold by construction;
   - ``"after_wls"`` (Fig. 11's step 5 after step 4; configs/fcs_paper.toml): ``du_pref = G_u^+ d_tau`` and the
     WLS answer is blended, ``u = delta (u0 + du) + (1 - delta) u_abs``; the base class pulls that back inside
     the position and rate bounds and flags it ``projected`` (CA_PROJECTED), so the limit guarantee holds, but
     the 5 % of ``u_abs`` is unprioritised;
5. WLS on the increment (eq 70, Algorithm 3) with warm start; ``u = u0 + du`` (before_wls).

Damping (``[allocation] incremental_line_search``, not in the paper): the increment is scaled by the largest
``alpha`` in ``1, 1/2, .., 1/256`` (else 0) for which the WLS cost of eq 70 evaluated through the *nonlinear*
model does not exceed its value at ``du = 0``. Why, and where it is on: docs/decisions/allocators.md ALL-3.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import numpy as np

from fcs.allocation import effectors, fused
from fcs.allocation.base import ABSOLUTE_ZERO_THRUST_N, AllocationResult, Allocator, Proposal, Sample

__all__ = ["Ca2Allocator", "IncrementalAllocator", "LINE_SEARCH_HALVINGS"]

_FD_STEP = 1e-6
"""Central-difference step for the finite-difference Jacobian (N and rad)."""

LINE_SEARCH_HALVINGS = 8
"""Smallest damping factor tried by the optional line search is 2**-8."""

_LEXICOGRAPHIC_TOL = 1e-12
"""Strict priority's line search: residual changes below this (N, N m) are rounding."""


class IncrementalAllocator(Allocator):
    """The incremental scheme shared by CA2 and CA3; subclasses supply the linearisation."""

    def _reset_warm_start(self) -> None:
        thrust_max = float(np.max(np.abs(np.concatenate([self._u_min[: self._n], self._u_max[: self._n]]))))
        # bounds on the Hessian norms of F_X, F_Z, M wrt u (per fan [[0, -+sin], [-+sin, -+T cos]], M times x)
        self._curvature = np.array([1.0, 1.0, float(np.max(np.abs(self._x_m)))]) * (thrust_max + 1.0)
        self._warm_du = np.zeros(2 * self._n)
        self._warm_w = np.zeros(2 * self._n, dtype=np.int8)

    @abstractmethod
    def _linearise(self, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(G, d)``: the effectiveness at ``u_model`` and the demand increment."""

    def _one_call_polar(self) -> tuple[bool, bool, float]:
        """What the one-call kernel linearises (:func:`fcs.allocation.fused.incremental_allocate_kernel`): CA3's
        polar rows (``polar``, their cartesian weighting, the smallest force with a direction) or CA2's ``G_u``."""
        return False, False, 0.0

    def _one_call_kernel(self) -> Any:
        """CA2's and CA3's own classes (a subclass may change any step: it takes the steps), weighted priority, CA2's
        analytic Jacobian: :func:`fcs.allocation.fused.incremental_allocate_kernel`."""
        s = self._settings
        polar, cartesian, min_force = self._one_call_polar()
        if (not self._own_built_in_class() or s.priority != "weighted"
                or (not polar and s.ca2_jacobian != "analytic")):
            return None
        m = 2 * self._n
        self._one_call_settings = (
            self._b_pinv, float(s.complementary_gain), s.complementary_filter == "after_wls", ABSOLUTE_ZERO_THRUST_N,
            polar, cartesian, min_force, self._wv, self._wv_diagonal, self._wu, self._wu_diagonal, float(s.gamma),
            int(s.i_max), bool(s.incremental_line_search), LINE_SEARCH_HALVINGS)
        # scratch the kernel writes and nothing keeps (bounds, locked, G_u, taus, the solve's rows, d, p_c, Wv)
        self._one_call_scratch = (*self._sample_arrays(), np.empty((3, m)), np.empty(3), np.empty(3), np.empty((3, 3)))
        return fused.load("incremental_allocate_kernel")

    def _allocate_in_one_call(self, demand: np.ndarray) -> AllocationResult | None:
        m = 2 * self._n
        du, working_set = np.empty(m), np.empty(m, dtype=np.int8)
        floats, flags = self._result_arrays()
        status, iterations, converged, scaling, code = self._one_call(
            self._u_cmd, self._lock, self._lock_command, self._u_min, self._u_max, self._step, self._x_m, demand,
            *self._one_call_settings, self._warm_du, self._warm_w, *self._one_call_scratch, du, working_set, floats,
            flags)
        if status != fused.ALLOCATED:
            return None
        working_set.setflags(write=False)  # the next warm start's, and the result's
        self._warm_du, self._warm_w = du, working_set
        return self._settled(demand, floats, flags, code, scaling, iterations, converged, working_set, ())

    def _strict_channels(self, sample: Sample, jacobian: np.ndarray, increment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strict priority's rows and targets on the channels ``[F_X, F_Z, M]`` (CA2: ``G_u`` and ``d_tau``)."""
        return jacobian, increment

    def _weights(self, sample: Sample) -> np.ndarray:
        """Wv for the rows of ``G`` (CA2: ``diag(wv_fx_fz_m)`` on ``[F_X, F_Z, M]``)."""
        return self._wv

    def _damping(self, sample: Sample, wv: np.ndarray, du: np.ndarray, du_pref: np.ndarray) -> float:
        """Largest ``alpha = 2**-j`` (j <= 8) whose nonlinear cost is not above the cost at 0, else 0.

        Weighted priority: the eq-70 cost. Strict priority: ``|g(u) - tau_c|`` of each channel through the nonlinear
        model compared level by level down ``strict_order``, then the effort: a step is taken when the first level
        that changes by more than the step's own second-order term (``curvature |step|^2 / 2``, the part the
        linearisation cannot see) improves and none above it got worse by more than that. So a level that cannot
        be met (a thrust-limited F_Z whose best tilt is a smooth maximum) stops at its maximum instead of
        stepping across it at the rate limit every sample, and the levels above stay within the linearisation
        error of the step, which vanishes as the steps do.
        """
        if self._settings.priority != "strict":
            return self._weighted_damping(sample, wv, du, du_pref)
        order = list(self._strict_order)
        curvature = self._curvature[order]

        def errors(step: np.ndarray) -> np.ndarray:
            return np.abs(effectors.tau(sample.u_model + step, self._x_m) - sample.tau_c)[order]

        def effort(step: np.ndarray) -> float:
            e = self._wu_diagonal * (step - du_pref)  # = Wu @ (step - du_pref), Wu diagonal
            return float(e @ e)

        at_zero, effort_zero = errors(np.zeros_like(du)), effort(np.zeros_like(du))

        def acceptable(step: np.ndarray) -> bool:
            slack = 0.5 * curvature * float(step @ step) + _LEXICOGRAPHIC_TOL
            for new, old, tol in zip(errors(step), at_zero, slack):
                if new < old - tol:
                    return True  # a real gain at this level, the ones above within the step's curvature
                if new > old + tol:
                    return False
            return effort(step) <= effort_zero + _LEXICOGRAPHIC_TOL

        alpha = 1.0
        for _ in range(LINE_SEARCH_HALVINGS + 1):
            if acceptable(alpha * du):
                return alpha
            alpha *= 0.5
        return 0.0

    @abstractmethod
    def _weighted_damping(self, sample: Sample, wv: np.ndarray, du: np.ndarray, du_pref: np.ndarray) -> float:
        """The weighted-priority :meth:`_damping`: the eq-70 cost through the nonlinear model, in one kernel."""

    def propose(self, sample: Sample) -> Proposal:
        """Complementary-filtered preferred increment, then WLS on the increment (eq 70)."""
        jacobian, increment = self._linearise(sample)
        if sample.any_locked:
            jacobian = np.array(jacobian, dtype=float)
            jacobian[:, sample.locked] = 0.0
        u0 = sample.u_model
        delta = float(self._settings.complementary_gain)
        after_wls = self._settings.complementary_filter == "after_wls"
        du_pref, u_abs = np.empty(len(u0)), np.empty(len(u0))
        if sample.any_locked or not self._kernels["preference_kernel"](  # the same, in one kernel, without locks
                self._b_pinv, sample.tau_c, u0, np.ascontiguousarray(jacobian), np.ascontiguousarray(increment), delta,
                after_wls, ABSOLUTE_ZERO_THRUST_N, du_pref, u_abs):
            u_abs = self._unconstrained_polar(sample.tau_c, sample)  # §4.6 absolute source
            u_incremental = u0 + effectors.minimum_norm_solution(jacobian, increment)  # eqs 68-69
            if after_wls:
                du_pref = u_incremental - u0
            else:
                u_cp = delta * u_incremental + (1.0 - delta) * u_abs  # §4.6 complementary filter, before the WLS
                du_pref = u_cp - u0
            if sample.any_locked:
                du_pref = np.where(sample.locked, 0.0, du_pref)
        rows, targets = (jacobian, increment)
        if self._settings.priority == "strict":
            rows, targets = self._strict_channels(sample, jacobian, increment)
        wv = self._weights(sample)
        result = self._solve(rows, targets, sample.du_lower, sample.du_upper, wv=wv,
                             wu=self._wu, u_pref=du_pref, u0=self._warm_du, W0=self._warm_w,
                             i_max=self._settings.i_max)
        du = result.u  # a new array (never changed in place)
        if self._settings.incremental_line_search:
            du = self._damping(sample, wv, du, du_pref) * du
        self._warm_du = du
        self._warm_w = result.working_set
        u = u0 + du
        if after_wls:  # §4.6 complementary filter after the WLS (Fig. 11); the base class projects and flags it
            u = np.where(sample.locked, u0, delta * u + (1.0 - delta) * u_abs)
        return Proposal(
            u=u,
            iterations=result.iterations,
            converged=result.converged,
            solver_working_set=result.working_set,
            level_iterations=result.level_iterations,
        )


class Ca2Allocator(IncrementalAllocator):
    """Incremental allocation on ``G_u = dg/du`` (eq 67) with the §4.6 drift correction."""

    method = "ca2"
    _ONE_CALL = True

    def _linearise(self, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
        """``G_u`` at the model position (eq 67) and ``d_tau = tau_c - g(u_model)``: the sample's own (the base class
        linearises there every step, for the attainable set; locked columns already zero), or by central
        differences (``ca2_jacobian = "finite_difference"``)."""
        if self._settings.ca2_jacobian == "finite_difference":
            u0 = sample.u_model
            jacobian = effectors.central_difference_jacobian(lambda u: effectors.tau(u, self._x_m), u0, _FD_STEP)
            return jacobian, sample.tau_c - effectors.tau(u0, self._x_m)
        return sample.effectiveness, sample.d_tau

    def _weighted_damping(self, sample: Sample, wv: np.ndarray, du: np.ndarray, du_pref: np.ndarray) -> float:
        """The eq-70 line search on the residual ``g(u) - tau_c`` with CA2's diagonal ``Wv`` and ``Wu``
        (:func:`fcs.allocation.kernels.weighted_damping_kernel`)."""
        return self._kernels["weighted_damping_kernel"](
            sample.u_model, np.ascontiguousarray(du, dtype=float), du_pref, sample.tau_c, self._wv_diagonal,
            self._wu_diagonal, float(self._settings.gamma), self._x_m, LINE_SEARCH_HALVINGS)
