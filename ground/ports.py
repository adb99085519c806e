"""The UDP ports of SITL instance N (docs/architecture.md §5): the ground link's and the simulation link's."""

from __future__ import annotations

GROUND_BASE_PORT = 14550
SIM_BASE_PORT = 14560
INSTANCE_PORT_STEP = 10


def ground_port(instance: int) -> int:
    """Ground-link UDP port of SITL instance ``instance`` (docs/architecture.md §5)."""
    _check_instance(instance)
    return GROUND_BASE_PORT + INSTANCE_PORT_STEP * instance


def sim_port(instance: int) -> int:
    """Simulation-link UDP port of SITL instance ``instance`` (docs/architecture.md §5)."""
    _check_instance(instance)
    return SIM_BASE_PORT + INSTANCE_PORT_STEP * instance


def _check_instance(instance: int) -> None:
    if not isinstance(instance, int) or isinstance(instance, bool) or not 0 <= instance <= 5000:
        raise ValueError(f"instance must be an integer in 0..5000 (got {instance!r})")
