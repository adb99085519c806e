"""Constraints activated in the paper's notation (ground/constraints.py): names, intervals, CA1's CA_WSETC."""

from __future__ import annotations

import numpy as np

from ground.constraints import active_intervals, constraints_activated, paper_symbol, thruster_tags

DT = 0.01


def test_thruster_tags_fore_and_rear() -> None:
    assert thruster_tags([1.0, -1.0]) == ("f", "r")
    assert thruster_tags([1.2, 1.2, -0.6, -0.6, -0.6, -0.6]) == ("f1", "f2", "r1", "r2", "r3", "r4")


def test_paper_symbols() -> None:
    assert paper_symbol("T", "upper", "box", "z,f") == ("\\bar{T}_{z,f}", "T\u0304_z,f")
    assert paper_symbol("Gamma", "lower", "rate", "r") == ("\\dot{\\underline{\\Gamma}}_{r}", "\u0393\u0332\u0307_r")
    assert paper_symbol("T", "upper", "position", "f")[0] == "\\bar{T}_{f}"


def test_intervals_merge_gaps_below_a_tenth_of_a_second() -> None:
    t = np.arange(1000) * DT
    hit = np.zeros(1000, dtype=bool)
    hit[100:200] = True      # 1.00-1.99
    hit[205:210] = True      # 2.05-2.09: 60 ms gap, merged
    hit[500:501] = True      # 5.00 alone
    hit[700:800:2] = True    # chatter every other sample: one interval
    assert active_intervals(t, hit) == ((1.0, 2.09), (5.0, 5.0), (7.0, 7.98))
    assert active_intervals(t, np.zeros(1000, dtype=bool)) == ()


def test_constraints_from_packed_working_sets() -> None:
    t = np.arange(300) * DT
    wset = np.zeros(300, dtype=np.int64)
    wrate = np.zeros(300, dtype=np.int64)
    wsetc = np.full(300, -1, dtype=np.int64)
    wset[50:150] = 0b0101                 # both thrusts at an upper bound...
    wrate[50:100] = 0b0011                # ...first the rate bound, then the position limit
    wset[200:210] = 0b10 << 6             # Gamma_wing at a lower bound (position)
    wsetc[:] = 0
    wsetc[50:150] = (0b01 << 4) | (0b01 << 6)  # CA1: Tz_f, Tz_r at the top of the cartesian box
    wsetc[120:130] |= 0b10                # and Tx_f at its bottom for a while
    actuator, cartesian = constraints_activated(t, wset, wrate, ("canard", "wing"), (1.0, -1.0), wsetc)
    got = {(c.label, c.symbol, c.samples, c.intervals) for c in actuator}
    assert got == {
        ("T_canard max", "\\bar{T}_{f}", 50, ((1.0, 1.49),)),
        ("T_canard max rate", "\\dot{\\bar{T}}_{f}", 50, ((0.5, 0.99),)),
        ("T_wing max", "\\bar{T}_{r}", 50, ((1.0, 1.49),)),
        ("T_wing max rate", "\\dot{\\bar{T}}_{r}", 50, ((0.5, 0.99),)),
        ("Gamma_wing min", "\\underline{\\Gamma}_{r}", 10, ((2.0, 2.09),)),
    }
    assert [(c.label, c.symbol, c.samples, c.intervals, c.space, c.kind) for c in cartesian] == [
        ("Tx_canard min", "\\underline{T}_{x,f}", 10, ((1.2, 1.29),), "cartesian", "box"),
        ("Tz_canard max", "\\bar{T}_{z,f}", 100, ((0.5, 1.49),), "cartesian", "box"),
        ("Tz_wing max", "\\bar{T}_{z,r}", 100, ((0.5, 1.49),), "cartesian", "box"),
    ]
    _, none = constraints_activated(t, wset, wrate, ("canard", "wing"), (1.0, -1.0), np.full(300, -1))
    assert none == ()


def test_strict_level_iterations_unpacked() -> None:
    from ground.metrics import level_iterations

    word = np.array([-1, 3 | 1 << 8 | 2 << 16, 1 | 1 << 8 | 1 << 16, 5 | 4 << 8])
    li = level_iterations(word)
    assert li.samples == 3 and li.max_iterations == (5, 4, 2)
    np.testing.assert_allclose(li.mean_iterations, (3.0, 2.0, 1.0))
    np.testing.assert_allclose(li.share, (9 / 18, 6 / 18, 3 / 18))
    assert level_iterations(np.full(4, -1)) is None
