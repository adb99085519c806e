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

import numpy as np

from fcs.allocation import effectors, kernels
from fcs.allocation.base import Sample
from fcs.allocation.ca2 import LINE_SEARCH_HALVINGS, IncrementalAllocator
from fcs.allocation.kernels import wrap_angle

__all__ = ["Ca3Allocator", "DIRECTION_MIN_FORCE_N", "wrap_angle"]

DIRECTION_MIN_FORCE_N = 1e-3
"""Below this resultant force (demanded or current) Gamma_tau is not controlled."""


_IDENTITY = np.eye(3)
_IDENTITY.flags.writeable = False


def _polar_to_cartesian(point: np.ndarray) -> np.ndarray:
    """``J_h = d tau / d p`` at ``p = [F_tau, Gamma_tau, M]``: the polar rows' first-order effect on [F_X, F_Z, M]
    (:func:`fcs.allocation.kernels.polar_weights_kernel` with ``Wv = I``)."""
    out = np.empty((3, 3))
    kernels.load()["polar_weights_kernel"](_IDENTITY, np.ascontiguousarray(point, dtype=float), True, out)
    return out


class Ca3Allocator(IncrementalAllocator):
    """Incremental allocation on the polar virtual controls (eqs 72-81) with the §4.6 drift correction."""

    method = "ca3"
    _ONE_CALL = True
    _demand_polar: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    """The last sample's ``(tau_c, p_c)`` (see :meth:`_polar_demand`)."""
    _sample_weights: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    """The last linearised sample's ``(tau_c, Wv)`` (see :meth:`_weights`)."""

    def _linearise(self, sample: Sample) -> tuple[np.ndarray, np.ndarray]:
        """``dp/du`` at the model position (eqs 77-81, derived) and ``d = p_c - p(u_model)``, angle wrapped (zero, and
        the Gamma_tau row zero, when a force is at most :data:`DIRECTION_MIN_FORCE_N`); with ``p_c`` and the sample's
        :meth:`_weights`, kept for the rest of the sample (:func:`fcs.allocation.kernels.ca3_linearise_kernel`)."""
        p_c, increment, weights = np.empty(3), np.empty(3), np.empty((3, 3))
        jacobian = np.empty((3, 2 * self._n))
        self._kernels["ca3_linearise_kernel"](sample.u_model, self._x_m, sample.tau_c, self._wv,
                                              self._settings.ca3_weighting != "paper", DIRECTION_MIN_FORCE_N, p_c,
                                              jacobian, increment, weights)
        self._demand_polar = (sample.tau_c, p_c)
        self._sample_weights = (sample.tau_c, weights)
        return jacobian, increment

    def _one_call_polar(self) -> tuple[bool, bool, float]:
        return True, self._settings.ca3_weighting != "paper", DIRECTION_MIN_FORCE_N

    def _polar_demand(self, sample: Sample) -> np.ndarray:
        """``p_c``, the demand in polar form (section 5.4), computed once per sample (read, never changed)."""
        cached_tau, p_c = self._demand_polar
        if cached_tau is not sample.tau_c:
            p_c = effectors.cartesian_demand_to_polar(sample.tau_c)
            self._demand_polar = (sample.tau_c, p_c)
        return p_c

    def _weights(self, sample: Sample) -> np.ndarray:
        """``Wv J_h(p_c)`` (``ca3_weighting = "cartesian"``) or ``diag(wv)`` on the polar rows (``"paper"``)."""
        cached_tau, weights = self._sample_weights
        if cached_tau is not sample.tau_c:  # not linearised at this sample (a subclass's order): computed here
            weights = np.empty((3, 3))
            self._kernels["polar_weights_kernel"](self._wv, self._polar_demand(sample),
                                                  self._settings.ca3_weighting != "paper", weights)
        return weights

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
