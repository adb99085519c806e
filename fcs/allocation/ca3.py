"""CA3: polar incremental allocation on the polar virtual controls (section 5, Fig. 12).

As CA2 (:mod:`.ca2`), but demand and model are ``p = [F_tau, Gamma_tau, M]`` (eqs 72-76 generalised):
``p_c`` is the cartesian demand in polar form (section 5.4), the increment is ``d = p_c - p(u0)`` with the
Gamma_tau difference wrapped to (-pi, pi], and the effectiveness is the analytic Jacobian ``dp/du``
(derived in :func:`.effectors.polar_virtual_jacobian`; eq 81 has typos).

Weighting of the polar rows (``[allocation] ca3_weighting``):

- ``"cartesian"`` (default): the cartesian priorities ``Wv = diag(wv_fx_fz_m)`` on ``[F_X, F_Z, M]`` pulled back
  to the polar rows through the Jacobian of ``p -> tau`` at the demand,
  ``Wv_polar = Wv J_h(p_c)``, ``J_h = [[cos Gc, -Fc sin Gc, 0], [-sin Gc, -Fc cos Gc, 0], [0, 0, 1]]``, so that
  ``||Wv_polar dp|| = ||Wv dtau||`` to first order: CA3 pursues the same priorities as CA1/CA2 (and the
  Gamma_tau row loses its weight as the demanded force goes to zero);
- ``"paper"``: ``diag(wv_fx_fz_m)`` applied to ``[F_tau, Gamma_tau, M]`` as the paper writes it (N, rad, N m).
  At F_tau ~ 10-20 N a Gamma_tau weight of 2 per rad is only 0.1-0.2 per N of lateral force, so under
  saturation CA3 then trades several newtons of F_X for a little F_tau (measured in the tests).

When the demanded or the current resultant force is below :data:`DIRECTION_MIN_FORCE_N`, its direction is
undefined: the Gamma_tau row and its demand increment are set to zero for that sample.
"""

from __future__ import annotations

import math

import numpy as np

from fcs.allocation import effectors
from fcs.allocation.base import Sample
from fcs.allocation.ca2 import LINE_SEARCH_HALVINGS, IncrementalAllocator
from fcs.allocation.kernels import wrap_angle

__all__ = ["Ca3Allocator", "DIRECTION_MIN_FORCE_N", "wrap_angle"]

DIRECTION_MIN_FORCE_N = 1e-3
"""Below this resultant force (demanded or current) Gamma_tau is not controlled."""


def _polar_to_cartesian(point: np.ndarray) -> np.ndarray:
    """``J_h = d tau / d p`` at ``p = [F_tau, Gamma_tau, M]``: the polar rows' first-order effect on [F_X, F_Z, M]."""
    force_n, direction_rad = float(point[0]), float(point[1])
    c, s = math.cos(direction_rad), math.sin(direction_rad)
    return np.array([[c, -force_n * s, 0.0], [-s, -force_n * c, 0.0], [0.0, 0.0, 1.0]])


class Ca3Allocator(IncrementalAllocator):
    """Incremental allocation on the polar virtual controls (eqs 72-81) with the §4.6 drift correction."""

    method = "ca3"
    _demand_polar: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    """The last sample's ``(tau_c, p_c)`` (see :meth:`_polar_demand`)."""

    def _linearise(self, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
        """``dp/du`` at the model position (eqs 77-81, derived) and ``d = p_c - p(u_model)``, angle wrapped."""
        u0 = sample.u_model
        p_c = self._polar_demand(sample)
        p_0, jacobian = effectors.polar_virtual_point_and_jacobian(
            u0, self._x_m, min_force_n=DIRECTION_MIN_FORCE_N, direction_if_zero_rad=float(p_c[1])
        )
        increment = p_c - p_0
        if p_c[0] > DIRECTION_MIN_FORCE_N and p_0[0] > DIRECTION_MIN_FORCE_N:
            increment[1] = wrap_angle(float(increment[1]))
        else:
            increment[1] = 0.0
            jacobian[1, :] = 0.0
        return jacobian, increment

    def _polar_demand(self, sample: Sample) -> np.ndarray:
        """``p_c``, the demand in polar form (section 5.4), computed once per sample (read, never changed)."""
        cached_tau, p_c = self._demand_polar
        if cached_tau is not sample.tau_c:
            p_c = effectors.cartesian_demand_to_polar(sample.tau_c)
            self._demand_polar = (sample.tau_c, p_c)
        return p_c

    def _weights(self, sample: Sample) -> np.ndarray:
        """``Wv J_h(p_c)`` (``ca3_weighting = "cartesian"``) or ``diag(wv)`` on the polar rows (``"paper"``)."""
        if self._settings.ca3_weighting == "paper":
            return self._wv
        return self._wv @ _polar_to_cartesian(self._polar_demand(sample))

    def _strict_channels(self, sample: Sample, jacobian: np.ndarray, increment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Strict priority's levels are on ``[F_X, F_Z, M]``: the polar rows taken back to them through
        ``J_h = d tau / d p`` at the current polar point (so the rows are ``J_h(p(u0)) dp/du``, by the chain rule
        the Jacobian of tau), and the targets the cartesian error ``tau_c - g(u0)``. Mapping through ``J_h`` at the
        demand instead (as the cartesian weighting does) moves the fixed point away from the levels' optimum under
        saturation, where the demand is far from the attainable set (measured: F_Z short by 2.0 N instead of 0.44 N
        at [8.1, -11.8, 0] on the paper vehicle)."""
        point = effectors.polar_virtual_controls(sample.u_model, self._x_m)
        rows = _polar_to_cartesian(point) @ jacobian
        if point[0] <= DIRECTION_MIN_FORCE_N:  # no direction: Gamma_tau's row is zero, use the cartesian Jacobian
            rows = effectors.tau_jacobian(sample.u_model, self._x_m)
            rows[:, sample.locked] = 0.0
        return rows, sample.tau_c - effectors.tau(sample.u_model, self._x_m)

    def _weighted_damping(self, sample: Sample, wv: np.ndarray, du: np.ndarray, du_pref: np.ndarray) -> float:
        """The eq-70 line search on the polar residual ``p(u) - p_c`` (Gamma_tau's entry wrapped, zero where a
        resultant force is ~0) with the full 3 x 3 ``Wv`` of :meth:`_weights`
        (:func:`fcs.allocation.kernels.polar_damping_kernel`)."""
        return self._kernels["polar_damping_kernel"](
            sample.u_model, np.ascontiguousarray(du, dtype=float), du_pref, self._wu_diagonal, self._x_m,
            self._polar_demand(sample), np.ascontiguousarray(wv, dtype=float), float(self._settings.gamma),
            DIRECTION_MIN_FORCE_N, LINE_SEARCH_HALVINGS)
