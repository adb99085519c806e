"""Lockstep CPU affinity: the FCS and the plant of one run on different cores (docs/decisions/timing.md TIM-4).

In lockstep the two processes hand each step to one another; when the kernel puts both on one core, each
hand-over waits for a context switch and the busy-poll window (WIR-15) of the one spins on the core the other
needs. Pinned to different cores, each keeps its own core warm.

Only a run that busy-polls (``--spin-us`` > 0: ``vtol-sim run`` / ``compare``, one run on the machine, WIR-15) is
pinned; campaigns, which run several at once, pass 0 and leave the kernel to place them. The decision is each
process's own, taken from what both know: the simulation link's port (instance N's is
14560 + 20 N). Slot ``port // 20`` puts the FCS on core ``slot % n`` and the plant on core ``(slot + 1) % n`` of
the ``n`` cores allowed, so runs of consecutive (or random) instances spread over the cores; the ground station's
receiver thread of such a run takes the plant's core (TIM-13). Nothing is pinned when
the machine has one core, when the process's affinity is already restricted (the user, ``taskset``, a container
quota or a campaign chose), when the machine is busy (a one-minute load average of ``cores`` or more, the run's own
share of it included: a pinned process cannot move to the core another program leaves idle; TIM-4 gives the
measurements), on a platform without ``os.sched_setaffinity``, or when ``VTOL_NO_AFFINITY=1``.
"""

from __future__ import annotations

import logging
import os

__all__ = ["ENV", "ROLES", "lockstep_core", "pin_lockstep"]

LOGGER = logging.getLogger(__name__)

ENV = "VTOL_NO_AFFINITY"
ROLES = {"fcs": 0, "plant": 1, "ground": 1}  # the ground receiver drains beside the plant (timing.md TIM-13)
_SLOT_STRIDE = 20  # plumbing/ports.py PORT_STRIDE: one slot per instance


def lockstep_core(role: str, sim_port: int, allowed: set[int], cpu_count: int | None,
                  load: float = 0.0) -> int | None:
    """The core ``role`` ("fcs", "plant" or "ground": its receiver thread) of the run on ``sim_port`` is pinned to, or
    None to leave it free.

    ``allowed`` is the process's affinity now, ``cpu_count`` the machine's cores, ``load`` its one-minute load
    average: a set narrower than the machine was chosen by someone (left as it is), one core leaves nothing to
    choose, and on a busy machine the kernel places better than a fixed core.
    """
    if cpu_count is None or cpu_count < 2 or len(allowed) != cpu_count or load >= cpu_count:
        return None
    cores = sorted(allowed)
    return cores[(sim_port // _SLOT_STRIDE + ROLES[role]) % len(cores)]


def pin_lockstep(role: str, sim_port: int, thread_id: int = 0) -> int | None:
    """Pin this process (or the thread of native id ``thread_id`` in it) as :func:`lockstep_core` says (unless
    ``VTOL_NO_AFFINITY=1``); the core, or None."""
    if os.environ.get(ENV, "") not in ("", "0") or not hasattr(os, "sched_setaffinity"):
        return None
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    core = lockstep_core(role, sim_port, os.sched_getaffinity(0), os.cpu_count(), load)
    if core is None:
        return None
    try:
        os.sched_setaffinity(thread_id, {core})
    except OSError as exc:  # a seccomp profile or a cgroup may refuse it: run unpinned
        LOGGER.info("%s: not pinned to core %d (%s)", role, core, exc)
        return None
    LOGGER.info("%s: pinned to core %d (lockstep; %s=1 leaves it free)", role, core, ENV)
    return core
