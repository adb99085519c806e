"""CA1: cartesian absolute allocation with the extended-thrust formulation (section 3, Fig. 8).

Per sample:

1. controls ``[Tx_1..Tx_n, Tz_1..Tz_n]`` with the constant effectiveness ``B`` (eqs 23-27);
2. the previous command in polar form ``(T0, Gamma0)`` (eqs 30-31: the model position kept by the base class);
3. its polar position+rate limits (eqs 51-54) turned into a cartesian box (eqs 35-50, four corners);
4. WLS (eq 55, Algorithm 1) with ``u_pref = B^+ tau_c`` (eq 28), warm-started from the previous cartesian
   answer and working set;
5. back to polar (eqs 30-31; a thrust of ~0 keeps the previous tilt; for a locked tilt the thrust is the
   answer's component along that tilt);
6. the return to the polar box, prioritised (not in the paper; docs/decisions/allocators.md
   ALL-5): the box of step 3 is a linearised over-approximation of the polar limits, so the polar answer can
   leave them. When it does, it is clipped into the polar position+rate bounds and the remaining shortfall is
   re-allocated by one WLS solve on the polar increment around the clipped point, with the exact polar bounds
   as the box and the same Wv / gamma (eq 70's form with ``G_u`` of eq 67 at the clipped point): the result is
   the prioritised optimum over the polar bounds to first order (the linearisation error is second order in
   the correction, ``~T dGamma^2``), and inside them exactly. This solve shares the iteration budget: it gets
   what step 4 left of ``i_max``; with nothing left the clipped point is used (the base class then reports no
   projection, since the clip happened here, but ``converged`` is False).

The base class's final projection stays as the guarantee (it moves nothing but rounding here).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fcs.allocation import effectors, fused
from fcs.allocation.base import BOUND_TOL, AllocationResult, Allocator, Proposal, Sample, Solved

__all__ = ["Ca1Allocator"]

_ZERO_THRUST_N = 1e-6
"""Below this thrust the tilt of CA1's cartesian answer is undefined: the previous tilt is kept."""


class Ca1Allocator(Allocator):
    """Extended-thrust (cartesian) allocation: constant B, polar limits mapped to a cartesian box."""

    method = "ca1"
    solver_space = "cartesian"
    _ONE_CALL = True

    def _one_call_kernel(self) -> Any:
        """CA1's own class (a subclass may change any step: it takes the steps) with weighted priority:
        :func:`fcs.allocation.fused.ca1_allocate_kernel`."""
        if not self._own_built_in_class() or self._settings.priority != "weighted":
            return None
        self._one_call_settings = (self._b, self._wv, self._wu_cartesian, self._wu, float(self._settings.gamma),
                                   int(self._settings.i_max), _ZERO_THRUST_N, BOUND_TOL)
        self._one_call_scratch = self._sample_arrays()
        return fused.load("ca1_allocate_kernel")

    def _allocate_in_one_call(self, demand: np.ndarray) -> AllocationResult | None:
        m = 2 * self._n
        # What the steps compute in numpy, computed the same way (no actuator locked, so u_model is the command):
        # eq 28's preference and, after a reset, the warm start
        u_pref = self._b_pinv @ demand
        warm = effectors.polar_to_cartesian(self._u_cmd) if self._warm_u is None else self._warm_u
        u_cartesian, working_set = np.empty(m), np.empty(m, dtype=np.int8)
        floats, flags = self._result_arrays()
        status, iterations, converged, scaling, code, corrected = self._one_call(
            self._u_cmd, self._lock, self._lock_command, self._u_min, self._u_max, self._step, self._x_m, demand,
            u_pref, warm, self._warm_w, *self._one_call_settings, *self._one_call_scratch, u_cartesian, working_set,
            floats, flags)
        if status != fused.ALLOCATED:
            return None
        working_set.setflags(write=False)  # the next warm start's, and the result's
        self._warm_u, self._warm_w = u_cartesian, working_set
        if corrected:
            self.polar_corrections += 1
        return self._settled(demand, floats, flags, code, scaling, iterations, converged, working_set, ())

    def _reset_warm_start(self) -> None:
        self._wu_cartesian = self._settings.wu_thrust * np.eye(2 * self._n)
        self._warm_u: np.ndarray | None = None
        self._warm_w = np.zeros(2 * self._n, dtype=np.int8)
        self.polar_corrections = 0
        """Number of calls whose cartesian answer left the polar bounds and was re-allocated (step 6)."""

    def propose(self, sample: Sample) -> Proposal:
        """Steps 1-6: the cartesian WLS answer in polar form, returned to the polar box with its priorities."""
        polar, result = self._solve_cartesian(sample)
        iterations, converged, levels = result.iterations, result.converged, result.level_iterations
        clipped = np.minimum(np.maximum(polar, sample.lower), sample.upper)
        if np.max(np.abs(clipped - polar)) > BOUND_TOL:
            self.polar_corrections += 1
            polar, correction = self._return_to_polar_box(sample, polar, clipped, self._settings.i_max - iterations)
            if correction is None:
                converged = False
            else:
                iterations += correction.iterations
                converged = converged and correction.converged
                levels = tuple(a + b for a, b in zip(levels, correction.level_iterations))
        return Proposal(
            u=polar,
            iterations=iterations,
            converged=converged,
            solver_working_set=result.working_set,
            level_iterations=levels,
        )

    def _solve_cartesian(self, sample: Sample) -> tuple[np.ndarray, Solved]:
        """Steps 1-5: eq 55 over the cartesian box around the previous command; its answer in polar form."""
        n = self._n
        thrust0, tilt0 = sample.u_model[:n], sample.u_model[n:]
        lower, upper = np.empty(2 * n), np.empty(2 * n)
        self._kernels["cartesian_box_kernel"](  # eqs 35-50 (limits.cartesian_box)
            thrust0, tilt0, sample.du_lower[:n], sample.du_upper[:n], sample.du_lower[n:], sample.du_upper[n:], lower,
            upper)
        u_pref = self._unconstrained_cartesian(sample.tau_c, sample)  # eq 28 (with locks)
        warm = effectors.polar_to_cartesian(sample.u_model) if self._warm_u is None else self._warm_u
        result = self._solve(self._b, sample.tau_c, lower, upper, wv=self._wv,
                             wu=self._wu_cartesian, u_pref=u_pref, u0=warm, W0=self._warm_w, i_max=self._settings.i_max,
                             memory="cartesian")
        self._warm_u = result.u  # new arrays, never changed in place
        self._warm_w = result.working_set
        polar = effectors.cartesian_to_polar_unchecked(result.u, n, tilt0, _ZERO_THRUST_N)  # eqs 30-31
        if not sample.any_locked:
            return polar, result
        tilt_locked = sample.locked[n:]
        if tilt_locked.any():  # a stuck tilt: the thrust is the answer's component along it
            along = result.u[:n] * np.cos(tilt0) + result.u[n:] * np.sin(tilt0)
            polar[:n] = np.where(tilt_locked, along, polar[:n])
            polar[n:] = np.where(tilt_locked, tilt0, polar[n:])
        return np.where(sample.locked, sample.u_model, polar), result

    def _return_to_polar_box(
        self, sample: Sample, polar: np.ndarray, clipped: np.ndarray, budget: int
    ) -> tuple[np.ndarray, Solved | None]:
        """Step 6: re-allocate the clipped answer's shortfall on the polar increment inside the polar bounds.

        ``min ||Wu (du - (polar - clipped))||^2 + gamma ||Wv (G_u(clipped) du - (tau_c - g(clipped)))||^2`` over
        ``sample.lower - clipped <= du <= sample.upper - clipped`` (eqs 67 and 70 at the clipped point); warm
        start ``du = 0`` with the clipped coordinates on their bounds (strict priority: the same levels). Returns
        ``(u, the solve)``; with ``budget <= 0`` the clipped point and None.
        """
        if budget <= 0:
            return clipped, None
        jacobian, tau_clipped = effectors.tau_and_jacobian(clipped, self._x_m)  # eq 67 and g(clipped)
        du_lower = sample.lower - clipped
        du_upper = sample.upper - clipped
        warm_w = np.zeros(2 * self._n, dtype=np.int8)
        warm_w[clipped > polar] = -1  # clipped up onto its lower bound
        warm_w[clipped < polar] = 1
        u_pref = polar - clipped
        if sample.any_locked:
            jacobian[:, sample.locked] = 0.0
            warm_w[sample.locked] = 0
            u_pref = np.where(sample.locked, 0.0, u_pref)
        correction = self._solve(jacobian, sample.tau_c - tau_clipped, du_lower, du_upper, wv=self._wv, wu=self._wu,
                                 u_pref=u_pref, u0=np.zeros(2 * self._n), W0=warm_w, i_max=budget, memory="polar")
        return clipped + correction.u, correction
