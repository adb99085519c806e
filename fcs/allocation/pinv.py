"""pinv: the unprioritised baseline (docs/architecture.md §3): one Newton step through the pseudo-inverse, then clip.

``u = u_prev + G_u(u_prev)^+ (tau_c - g(u_prev))`` (eqs 67-69 applied to the remaining error); the base class
clips the answer into the position and rate bounds. No solver, no weights.
"""

from __future__ import annotations

import numpy as np

from fcs.allocation import effectors
from fcs.allocation.base import Allocator, Proposal, Sample

__all__ = ["PinvAllocator"]


class PinvAllocator(Allocator):
    """Pseudo-inverse of the Jacobian at the previous command, then clipping (base class)."""

    method = "pinv"
    solver_space = "none"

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
