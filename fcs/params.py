"""The FCS parameter table (docs/architecture.md §5), served by the PARAM_* protocol.

This module holds the current values; the names, ranges and the check of a requested change are
:mod:`plumbing.param_specs`' (the ground station checks with them before it sends). What a change does (rebuild the
allocator, retune a gain) is the app's business (:mod:`fcs.app`). All values travel as REAL32 (integers carried as
floats). A refused request changes nothing; the caller answers with the unchanged value and a STATUSTEXT giving
the reason.
"""

from __future__ import annotations

from typing import Mapping

from plumbing.dialect import ParamValue
from plumbing.param_specs import (
    PARAM_SPECS,
    ParamError,
    ParamSpec,
    check_set,
    checked_value,
    method_code,
    method_name,
)

__all__ = [
    "ParamError",
    "ParamSpec",
    "ParamTable",
    "PARAM_SPECS",
    "method_code",
    "method_name",
    "param_id_text",
]


def param_id_text(raw: str | bytes) -> str:
    """A PARAM_* ``param_id`` field as text: NUL padding removed (16 characters at most)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class ParamTable:
    """Current values of :data:`PARAM_SPECS`.

    Parameters
    ----------
    initial
        A value for every parameter (each checked against its range).
    specs
        The table definition (the project's by default).
    """

    def __init__(self, initial: Mapping[str, float], specs: tuple[ParamSpec, ...] = PARAM_SPECS) -> None:
        self._specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._by_name = {s.name: s for s in specs}
        if len(self._index) != len(specs):
            raise ValueError("duplicate parameter names")
        missing = [s.name for s in specs if s.name not in initial]
        unknown = [k for k in initial if k not in self._index]
        if missing or unknown:
            raise ParamError(f"initial values: missing {missing}, unknown {unknown}")
        self._values: list[float] = [0.0] * len(specs)
        for name, value in initial.items():
            self._values[self._index[name]] = checked_value(self._specs[self._index[name]], value)

    @property
    def count(self) -> int:
        """Number of parameters."""
        return len(self._specs)

    def names(self) -> tuple[str, ...]:
        """Names in index order."""
        return tuple(s.name for s in self._specs)

    def spec(self, name: str) -> ParamSpec:
        """The definition of ``name``."""
        return self._specs[self._lookup(name)]

    def _lookup(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def value(self, name: str) -> float:
        """Current value of ``name``."""
        return self._values[self._lookup(name)]

    def read(self, name: str) -> ParamValue:
        """The PARAM_VALUE of ``name``."""
        i = self._lookup(name)
        return ParamValue(self._specs[i].name, self._values[i], i, len(self._specs))

    def read_index(self, index: int) -> ParamValue:
        """The PARAM_VALUE at ``index``."""
        if not 0 <= index < len(self._specs):
            raise ParamError(f"parameter index {index} out of range 0..{len(self._specs) - 1}")
        return ParamValue(self._specs[index].name, self._values[index], index, len(self._specs))

    def read_all(self) -> list[ParamValue]:
        """Every PARAM_VALUE, in index order (the answer to PARAM_REQUEST_LIST)."""
        return [self.read_index(i) for i in range(len(self._specs))]

    def check(self, name: str, value: float) -> float:
        """Validate a PARAM_SET of ``name`` to ``value``; return the value that would be stored.

        Raises
        ------
        ParamError
            Unknown name, read-only, non-finite, non-integer where an integer is needed, or out of range.
        """
        return check_set(name, value, self._by_name)

    def set(self, name: str, value: float) -> ParamValue:
        """Check and store ``value``; return the new PARAM_VALUE (raises :class:`ParamError`, changing nothing)."""
        v = self.check(name, value)
        self._values[self._index[name]] = v
        return self.read(name)

    def update_read_only(self, name: str, value: float) -> None:
        """Store an FCS-maintained value (e.g. SP_QUEUED); only for read-only parameters."""
        spec = self.spec(name)
        if not spec.read_only:
            raise ParamError(f"{name}: not an FCS-maintained (read-only) parameter")
        self._values[self._index[name]] = checked_value(spec, value)
