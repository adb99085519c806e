"""The UDP ports of SITL instance N as the ground station names them (:func:`plumbing.ports.instance_ports`)."""

from __future__ import annotations

from plumbing.ports import instance_ports


def ground_port(instance: int) -> int:
    """Ground-link UDP port of SITL instance ``instance`` (:func:`plumbing.ports.instance_ports`)."""
    return instance_ports(instance).ground


def sim_port(instance: int) -> int:
    """Simulation-link UDP port of SITL instance ``instance`` (:func:`plumbing.ports.instance_ports`)."""
    return instance_ports(instance).sim
