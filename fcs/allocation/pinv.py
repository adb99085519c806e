"""pinv: the unprioritised baseline (docs/architecture.md §3): one Newton step through the pseudo-inverse, then clip.

``u = u_prev + G_u(u_prev)^+ (tau_c - g(u_prev))`` (eqs 67-69 applied to the remaining error); the base class
clips the answer into the position and rate bounds. No solver, no weights.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fcs.allocation import effectors, fused
from fcs.allocation.base import AllocationResult, Allocator, Proposal, Sample

__all__ = ["PinvAllocator"]


class PinvAllocator(Allocator):
    """Pseudo-inverse of the Jacobian at the previous command, then clipping (base class)."""

    method = "pinv"
    solver_space = "none"
    _ONE_CALL = True

    def _one_call_kernel(self) -> Any:
        """pinv's own class (a subclass may change the step: it takes the steps):
        :func:`fcs.allocation.fused.pinv_allocate_kernel`."""
        if not self._own_built_in_class():
            return None
        m = 2 * self._n
        self._one_call_scratch = self._sample_arrays()
        self._no_working_set = np.zeros(m, dtype=np.int8)  # no solver: every result's, read-only
        self._no_working_set.flags.writeable = False
        return fused.load("pinv_allocate_kernel")

    def _allocate_in_one_call(self, demand: np.ndarray) -> AllocationResult | None:
        floats, flags = self._result_arrays()
        status, iterations, converged, scaling, code = self._one_call(
            self._u_cmd, self._lock, self._lock_command, self._u_min, self._u_max, self._step, self._x_m, demand,
            *self._one_call_scratch, floats, flags)
        if status != fused.ALLOCATED:
            return None
        return self._settled(demand, floats, flags, code, scaling, iterations, converged, self._no_working_set, ())

    def propose(self, sample: Sample) -> Proposal:
        """``u_model + pinv(G_u) (tau_c - g(u_model))``, locked columns removed (eqs 67-69)."""
        # the sample's own linearisation (the base class computes G_u, locked columns zero, and d_tau every step)
        du = effectors.minimum_norm_solution(sample.effectiveness, sample.d_tau)
        return Proposal(
            u=sample.u_model + du,
            iterations=0,
            converged=True,
            solver_working_set=np.zeros(2 * self._n, dtype=np.int8),
        )
