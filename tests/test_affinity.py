"""Lockstep CPU affinity (plumbing/affinity.py): which core each process of a run takes, and when none."""

from __future__ import annotations

import os
import socket
import threading

import pytest

from ground.link import GroundLink
from plumbing import affinity
from plumbing.ports import instance_ports
from tests.ground.test_fake_fcs import free_udp_port, wait_for


@pytest.mark.parametrize("instance", [0, 1, 7, 42])
def test_the_fcs_and_the_plant_of_a_run_take_different_cores_and_instances_spread(instance: int) -> None:
    port = instance_ports(instance).sim
    for cores in ({0, 1}, {0, 1, 2, 3}):
        fcs = affinity.lockstep_core("fcs", port, cores, len(cores))
        plant = affinity.lockstep_core("plant", port, cores, len(cores))
        assert fcs in cores and plant in cores and fcs != plant
    two = {0, 1}
    neighbour = instance_ports(instance + 1).sim
    assert affinity.lockstep_core("fcs", port, two, 2) != affinity.lockstep_core("fcs", neighbour, two, 2)


def test_nothing_is_pinned_on_one_core_or_when_affinity_was_already_restricted() -> None:
    port = instance_ports(0).sim
    assert affinity.lockstep_core("fcs", port, {0}, 1) is None
    assert affinity.lockstep_core("plant", port, {3}, 4) is None  # taskset, a cgroup: someone chose
    assert affinity.lockstep_core("fcs", port, {0, 1}, None) is None
    assert affinity.lockstep_core("fcs", port, {0, 1}, 2, load=0.5) is not None
    assert affinity.lockstep_core("fcs", port, {0, 1}, 2, load=1.6) is not None  # the last runs' own load
    assert affinity.lockstep_core("fcs", port, {0, 1}, 2, load=2.0) is None  # busy: the kernel places better
    assert affinity.lockstep_core("fcs", port, {0, 1, 2, 3}, 4, load=3.5) is not None
    assert affinity.lockstep_core("fcs", port, {0, 1, 2, 3}, 4, load=4.0) is None


def test_the_opt_out_and_a_restricted_process_leave_affinity_as_it_is(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[set[int]] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cores: calls.append(set(cores)), raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    monkeypatch.setenv(affinity.ENV, "1")
    assert affinity.pin_lockstep("fcs", instance_ports(0).sim) is None and not calls
    monkeypatch.delenv(affinity.ENV)
    core = affinity.pin_lockstep("plant", instance_ports(0).sim)
    assert core is not None and calls == [{core}]
    monkeypatch.setattr(os, "cpu_count", lambda: 4)  # two of four allowed: restricted
    assert affinity.pin_lockstep("fcs", instance_ports(0).sim) is None and len(calls) == 1


def test_a_refused_pin_runs_unpinned(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(pid: int, cores: set[int]) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse, raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    monkeypatch.delenv(affinity.ENV, raising=False)
    assert affinity.pin_lockstep("fcs", instance_ports(0).sim) is None


def test_pin_lockstep_pins_the_thread_it_is_given(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[int, set[int]]] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cores: calls.append((tid, set(cores))), raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    monkeypatch.delenv(affinity.ENV, raising=False)
    port = instance_ports(3).sim
    core = affinity.pin_lockstep("ground", port, 4242)
    assert calls == [(4242, {core})] and core == affinity.lockstep_core("plant", port, {0, 1}, 2)


def _send_garbage(port: int, count: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        for i in range(count):
            sender.sendto(b"not mavlink %d" % i, ("127.0.0.1", port))


@pytest.mark.parametrize("opt_out", [False, True])
def test_the_ground_receiver_of_a_busy_polling_run_drains_beside_the_plant_and_yields_per_datagram(
        monkeypatch: pytest.MonkeyPatch, opt_out: bool) -> None:
    pins: list[tuple[int, set[int]]] = []
    yields: list[int] = []
    monkeypatch.setattr(os, "sched_setaffinity", lambda tid, cores: pins.append((tid, set(cores))), raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.2, 0.2))
    monkeypatch.setattr(os, "sched_yield", lambda: yields.append(1))
    if opt_out:
        monkeypatch.setenv(affinity.ENV, "1")
    else:
        monkeypatch.delenv(affinity.ENV, raising=False)
    port = free_udp_port()
    sim = instance_ports(5).sim
    with GroundLink(port=port) as link:
        receiver = next(t for t in threading.enumerate() if t.name == f"ground-link-{port}")
        core = link.drain_beside_plant(sim)
        _send_garbage(port, 25)
        assert wait_for(lambda: link.stats.bad_datagrams == 25)
        if opt_out:
            assert core is None and not pins and not yields  # not pinned: nothing changes
        else:
            assert core == affinity.lockstep_core("plant", sim, {0, 1}, 2)
            assert pins == [(receiver.native_id, {core})]
            assert wait_for(lambda: len(yields) == 25)  # once per datagram, also for the dropped ones
