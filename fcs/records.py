"""Immutable per-step records that are cheap to make (docs/decisions/timing.md TIM-14).

The control step makes four records a step (ControlOutput, AllocationResult, StepRecord, StepOutput: 38 fields).
A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__``, a call per field
(its own ``__setattr__`` refuses): 1.9 us for ten fields on this machine kind, against 0.7 us for an ``__init__``
that stores them in the new instance's ``__dict__``. :func:`record` is ``dataclass(frozen=True, eq=False)`` with
such an ``__init__``, the same parameters and defaults; in every other way the class is that frozen dataclass
(``dataclasses.fields`` and ``replace``, the repr, FrozenInstanceError on assignment).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

__all__ = ["record"]

T = TypeVar("T")


def record(cls: type[T]) -> type[T]:
    """``cls`` as a frozen dataclass without equality (identity, as its arrays cannot compare), whose ``__init__``
    stores the fields directly (module docstring). A field with a ``default_factory`` is refused (TypeError)."""
    cls = dataclasses.dataclass(frozen=True, eq=False)(cls)
    fields = dataclasses.fields(cls)
    namespace: dict[str, Any] = {}
    parameters = []
    for field in fields:
        if field.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{field.name}: a record's field cannot have a default_factory")
        if field.default is dataclasses.MISSING:
            parameters.append(field.name)
        else:
            namespace[f"_default_{field.name}"] = field.default
            parameters.append(f"{field.name}=_default_{field.name}")
    stores = "".join(f"    fields[{field.name!r}] = {field.name}\n" for field in fields)
    source = f"def __init__(self, {', '.join(parameters)}):\n    fields = self.__dict__\n{stores}"
    exec(source, namespace)  # noqa: S102 - generated from the dataclass's own field names, as dataclasses does
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[misc]
    return cls
