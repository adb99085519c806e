"""plumbing/ports.py: the ports of an instance, and no two instances sharing one."""

from __future__ import annotations

import pytest

from plumbing.ports import MAX_INSTANCE, instance_ports


def test_instance_0_keeps_the_ports_every_mavlink_tool_expects_and_each_instance_adds_20() -> None:
    assert (instance_ports(0).ground, instance_ports(0).sim) == (14550, 14560)
    assert (instance_ports(1).ground, instance_ports(1).sim) == (14570, 14580)
    assert instance_ports(7).by_use() == {"ground link": 14550 + 140, "simulation link": 14560 + 140}


def test_neighbouring_instances_never_share_a_port_and_every_port_fits_in_16_bits() -> None:
    # the bug of a stride of 10: instance N's simulation port was instance N + 1's ground port
    for n in range(MAX_INSTANCE):
        mine, next_ones = instance_ports(n), instance_ports(n + 1)
        assert {mine.ground, mine.sim}.isdisjoint({next_ones.ground, next_ones.sim}), n
        assert mine.ground != mine.sim
    assert max(instance_ports(MAX_INSTANCE).by_use().values()) <= 65535
    every = [port for n in range(MAX_INSTANCE + 1) for port in instance_ports(n).by_use().values()]
    assert len(set(every)) == len(every) == 2 * (MAX_INSTANCE + 1)  # no two instances at all share a port


@pytest.mark.parametrize("bad", [-1, MAX_INSTANCE + 1, True, 1.0, "3"])
def test_an_instance_outside_the_range_is_refused(bad: object) -> None:
    with pytest.raises(ValueError, match=rf"instance must be an integer in 0\.\.{MAX_INSTANCE}"):
        instance_ports(bad)  # type: ignore[arg-type]
