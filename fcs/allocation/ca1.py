"""CA1: cartesian absolute allocation with the extended-thrust formulation (section 3, Fig. 8).

Per sample:

1. controls ``[Tx_1..Tx_n, Tz_1..Tz_n]`` with the constant effectiveness ``B`` (eqs 23-27);
2. the previous command in polar form ``(T0, Gamma0)`` (eqs 30-31: the model position kept by the base class);
3. its polar position+rate limits (eqs 51-54) turned into a cartesian box (eqs 35-50, four corners);
4. WLS (eq 55, Algorithm 1) with ``u_pref = B^+ tau_c`` (eq 28), warm-started from the previous cartesian
   answer and working set;
5. back to polar (eqs 30-31; a thrust of ~0 keeps the previous tilt; for a locked tilt the thrust is the
   answer's component along that tilt).

The box is a linearised over-approximation of the polar limits, so the polar answer can leave them; the base
class's final projection pulls it back and counts it (:attr:`projections`, ``projected``).
"""

from __future__ import annotations

import numpy as np

from fcs.allocation import effectors
from fcs.allocation.base import Allocator, Proposal, Sample
from fcs.allocation.limits import cartesian_box
from fcs.allocation.wls import solve_wls

__all__ = ["Ca1Allocator"]

_ZERO_THRUST_N = 1e-6
"""Below this thrust the tilt of CA1's cartesian answer is undefined: the previous tilt is kept."""


class Ca1Allocator(Allocator):
    """Extended-thrust (cartesian) allocation: constant B, polar limits mapped to a cartesian box."""

    method = "ca1"

    def _reset_warm_start(self) -> None:
        self._wu_cartesian = self._settings.wu_thrust * np.eye(2 * self._n)
        self._warm_u: np.ndarray | None = None
        self._warm_w = np.zeros(2 * self._n, dtype=np.int8)

    def _transform(self, sample: Sample) -> Proposal:
        """Solve eq 55 over the cartesian box around the previous command; return the polar answer."""
        n = self._n
        b = self._b
        thrust0, tilt0 = sample.u_model[:n], sample.u_model[n:]
        lower, upper = cartesian_box(
            thrust0, tilt0, sample.du_lower[:n], sample.du_upper[:n], sample.du_lower[n:], sample.du_upper[n:]
        )
        u_pref = self._unconstrained_cartesian(sample.tau_c, sample)  # eq 28 (with locks)
        warm = effectors.polar_to_cartesian(sample.u_model) if self._warm_u is None else self._warm_u
        result = solve_wls(
            b,
            sample.tau_c,
            lower,
            upper,
            Wv=self._wv,
            Wu=self._wu_cartesian,
            u_pref=u_pref,
            gamma=self._settings.gamma,
            u0=warm,
            W0=self._warm_w,
            i_max=self._settings.i_max,
        )
        self._warm_u = np.array(result.u, dtype=float)
        self._warm_w = np.array(result.working_set, dtype=np.int8)
        polar = effectors.cartesian_to_polar(result.u, tilt0, zero_thrust_n=_ZERO_THRUST_N)  # eqs 30-31
        tilt_locked = sample.locked[n:]
        if tilt_locked.any():  # a stuck tilt: the thrust is the answer's component along it
            along = result.u[:n] * np.cos(tilt0) + result.u[n:] * np.sin(tilt0)
            polar[:n] = np.where(tilt_locked, along, polar[:n])
            polar[n:] = np.where(tilt_locked, tilt0, polar[n:])
        return Proposal(
            u=polar,
            iterations=result.iterations,
            converged=result.converged,
            solver_working_set=result.working_set,
        )
