"""fcs/records.py: a record is the frozen dataclass it replaces (fields, defaults, replace, refusal of assignment,
identity equality), made without a call per field."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fcs.allocation.base import AllocationResult
from fcs.control.controller import ControlOutput
from fcs.mavlink.telemetry import StepRecord
from fcs.records import record
from fcs.step.output import StepOutput


@record
class _Probe:
    """A probe record."""

    a: np.ndarray
    b: int
    c: str = "c"
    d: float = math.inf
    e: tuple[int, ...] = ()


_Oracle = dataclasses.make_dataclass(  # the plain frozen dataclass of the same fields: what a record must equal
    "_Oracle", [(f.name, f.type, f.default) if f.default is not dataclasses.MISSING else (f.name, f.type)
                for f in dataclasses.fields(_Probe)], frozen=True, eq=False)


@pytest.mark.parametrize("args, kwargs", [
    ((np.zeros(2), 1), {}),
    ((np.ones(3), 2, "x"), {"e": (1, 2)}),
    ((), {"b": 3, "a": np.arange(4.0), "d": 0.5}),
    ((np.zeros(1), 4, "y", -1.0, (5,)), {}),
])
def test_a_record_is_made_as_the_frozen_dataclass_would_be(args: tuple, kwargs: dict) -> None:
    made, oracle = _Probe(*args, **kwargs), _Oracle(*args, **kwargs)
    assert [f.name for f in dataclasses.fields(made)] == [f.name for f in dataclasses.fields(oracle)]
    assert set(vars(made)) == set(vars(oracle))
    for name in vars(oracle):
        assert getattr(made, name) is getattr(oracle, name)
    assert repr(made).replace("_Probe", "_Oracle") == repr(oracle)


def test_a_record_refuses_assignment_and_compares_by_identity() -> None:
    made = _Probe(np.zeros(2), 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.b = 2  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        del made.b  # type: ignore[misc]
    again = _Probe(made.a, 1)
    assert made == made and made != again  # identity: arrays have no truth value to compare
    changed = dataclasses.replace(made, b=7)
    assert (changed.b, changed.a is made.a, made.b) == (7, True, 1)
    with pytest.raises(TypeError):
        _Probe(np.zeros(2))  # a missing field, as a dataclass says
    with pytest.raises(TypeError):
        _Probe(np.zeros(2), 1, nope=3)  # type: ignore[call-arg]


def test_a_default_factory_is_refused() -> None:
    with pytest.raises(TypeError, match="default_factory"):
        @record
        class _Bad:
            a: list[int] = dataclasses.field(default_factory=list)


@pytest.mark.parametrize("cls", [AllocationResult, ControlOutput, StepRecord, StepOutput])
def test_the_steps_records_are_records(cls: type) -> None:
    """Frozen dataclasses whose __init__ stores into the instance's dict: no object.__setattr__ per field."""
    assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen and not cls.__dataclass_params__.eq
    code = cls.__init__.__code__
    assert "__dataclass_builtins_object__" not in code.co_names and "__dict__" in code.co_names
    assert code.co_varnames[1:code.co_argcount] == tuple(f.name for f in dataclasses.fields(cls))
