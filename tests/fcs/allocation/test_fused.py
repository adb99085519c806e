"""The one-call allocation (fcs/allocation/fused.py) against the steps it replaces, bit for bit.

Two allocators of each built-in fly the same demand sequence from the same start: one with its one compiled call,
one with it removed (``_one_call = None``: prepare, propose, the projection and settle from Python). Every field of
every result, the warm start and the projection count must be identical, on sequences that saturate the limits,
reverse, lock an actuator in the middle (the one call hands those samples to the steps) and unlock it again, and
under the settings the kernel covers (the complementary filter before and after the WLS, the line search on and
off, CA3's two weightings); and the settings it does not cover take the steps.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fcs.allocation import Allocator, fused, make_allocator
from fcs.allocation.ca2 import Ca2Allocator
from fcs.config import FcsConfig, load_fcs, load_vehicle
from plumbing import compiled

ROOT = Path(__file__).resolve().parents[3]
FCS = load_fcs(ROOT / "configs" / "fcs.toml")
PAPER = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
SIX_FAN = load_vehicle(ROOT / "configs" / "vehicles" / "six_fan.toml")

pytestmark = pytest.mark.skipif(not compiled.enabled(), reason="the one call is compiled only")


def _settings(**changes: object) -> FcsConfig:
    return dataclasses.replace(FCS, allocation=dataclasses.replace(FCS.allocation, **changes))


def _demands(seed: int, steps: int) -> np.ndarray:
    """Hover, then random steps and ramps well beyond the attainable set (F_X, F_Z in N, M in N m)."""
    rng = np.random.default_rng(seed)
    hover = np.array([0.0, -9.81, 0.0])
    out = []
    target = hover
    for k in range(steps):
        if k % 25 == 0:
            target = hover + rng.normal(0.0, [8.0, 8.0, 1.5])
        out.append(target + rng.normal(0.0, [0.2, 0.2, 0.05]))
    return np.array(out)


def _pair(method: str, vehicle, settings: FcsConfig) -> tuple[Allocator, Allocator]:
    one, steps = (make_allocator(method, vehicle, settings) for _ in range(2))
    assert one._one_call is not None, f"{method}: the one call was expected for these settings"
    steps._one_call = None
    for a in (one, steps):
        a.reset(vehicle.hover_trim())
    return one, steps


def _same(a, b) -> None:
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), field.name
            assert x.tobytes() == y.tobytes(), field.name  # the same bits, signed zeros too
            assert not x.flags.writeable, field.name
        else:
            assert x == y or (x != x and y != y), field.name


def _fly_both(one: Allocator, steps: Allocator, demands: np.ndarray, lock_at: tuple[int, int] | None = None) -> None:
    for k, tau_c in enumerate(demands):
        if lock_at is not None and k == lock_at[0]:
            for a in (one, steps):
                a.set_locked(1, float(a.u_previous[1]))  # the second fan's thrust stuck where it is
        if lock_at is not None and k == lock_at[1]:
            for a in (one, steps):
                a.set_locked(1, None)
        _same(one.allocate(tau_c), steps.allocate(tau_c))
    assert one.projections == steps.projections
    assert getattr(one, "polar_corrections", 0) == getattr(steps, "polar_corrections", 0)
    for warm in ("_warm_du", "_warm_u", "_warm_w"):  # CA2/CA3's, CA1's, every solver's
        if hasattr(one, warm):
            assert getattr(one, warm).tobytes() == getattr(steps, warm).tobytes(), warm


CASES = [
    ("pinv", {}),
    ("ca1", {}),
    ("ca2", {}),
    ("ca2", {"complementary_filter": "after_wls"}),
    ("ca2", {"incremental_line_search": False}),
    ("ca3", {}),
    ("ca3", {"ca3_weighting": "paper"}),
    ("ca3", {"incremental_line_search": False, "complementary_filter": "after_wls"}),
]


@pytest.mark.parametrize("method, changes", CASES, ids=[f"{m}-{'-'.join(c) or 'default'}" for m, c in CASES])
@pytest.mark.parametrize("vehicle", [PAPER, SIX_FAN], ids=["paper", "six_fan"])
def test_one_call_gives_the_steps_results_bit_for_bit(method: str, changes: dict, vehicle) -> None:
    one, steps = _pair(method, vehicle, _settings(**changes))
    _fly_both(one, steps, _demands(seed=7, steps=300), lock_at=(120, 180))


def test_the_one_call_is_taken_and_a_locked_sample_takes_the_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    one = make_allocator("ca2", PAPER, FCS)
    one.reset(PAPER.hover_trim())
    calls = {"one": 0, "steps": 0}
    original_propose = Ca2Allocator.propose

    def counting_propose(self, sample):  # the steps' transformation
        calls["steps"] += 1
        return original_propose(self, sample)

    original_one_call = one._one_call

    def counting_one_call(*args):
        calls["one"] += 1
        return original_one_call(*args)

    monkeypatch.setattr(Ca2Allocator, "propose", counting_propose)
    one._one_call = counting_one_call
    demand = np.array([1.0, -9.81, 0.0])
    one.allocate(demand)
    assert calls == {"one": 1, "steps": 0}
    one.set_locked(0, float(one.u_previous[0]))
    one.allocate(demand)
    assert calls == {"one": 2, "steps": 1}  # tried, handed over: an actuator is locked


@pytest.mark.parametrize("method, changes", [
    ("ca2", {"priority": "strict"}),
    ("ca3", {"priority": "strict"}),
    ("ca2", {"ca2_jacobian": "finite_difference"}),
    ("ca1", {"priority": "strict"}),
])
def test_settings_the_one_call_does_not_cover_take_the_steps(method: str, changes: dict) -> None:
    assert make_allocator(method, PAPER, _settings(**changes))._one_call is None


def test_a_subclass_takes_the_steps() -> None:
    class Mine(Ca2Allocator):  # a plug-in built on CA2 may change any step
        pass

    class Flagged(Ca2Allocator):  # even one that sets the built-ins' private flag: its override must run
        _ONE_CALL = True

        def _linearise(self, sample):
            raise RuntimeError("my linearisation ran")

    assert Mine(PAPER, FCS)._one_call is None
    flagged = Flagged(PAPER, FCS)
    assert flagged._one_call is None
    flagged.reset(PAPER.hover_trim())
    with pytest.raises(RuntimeError, match="my linearisation ran"):
        flagged.allocate(np.array([0.0, -9.81, 0.0]))
    assert Ca2Allocator(PAPER, FCS)._one_call is fused.load("incremental_allocate_kernel")
