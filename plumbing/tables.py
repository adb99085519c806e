"""Reading a TOML settings file table by table: typed getters whose every error names the file, the key and the
reason (``configs/x.toml: thruster[1].tilt_min_deg: must be < tilt_max_deg (got 120.0 >= 100.0)``).

The vehicle file's reader (:mod:`plumbing.vehicle`), the FCS settings file's (:mod:`plumbing.fcs_settings`) and its
pilot limits' (:mod:`plumbing.pilot_limits`) are written with it, so the three word their errors alike.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Table", "read_toml", "toml_float"]


def toml_float(value: int | float) -> float:
    """A TOML number as a float. A TOML integer may be too large for any float (``mass_kg = 1000...0``, 400
    digits), where ``float`` raises OverflowError: it is infinite here, and so refused as not finite by every
    reader that checks (the readers of the vehicle, FCS, plant, ACM and campaign files all call this)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


class ConfigError(ValueError):
    """A configuration file is unreadable, or a key in it is unknown, missing, mistyped or out of range.

    Parameters
    ----------
    path
        The file, as given to the loader.
    key
        Dotted key, e.g. ``thruster[1].tilt_min_deg``; empty when the file as a whole is at fault.
    reason
        What is wrong, including the offending value where there is one.
    """

    def __init__(self, path: str | Path, key: str, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        where = f"{self.path}: {key}" if key else self.path
        super().__init__(f"{where}: {reason}")


class Table:
    """One TOML table being read: typed getters that name file and key, and a check for unknown keys."""

    def __init__(self, path: str | Path, prefix: str, data: Any, allowed: tuple[str, ...] | None) -> None:
        self.path = path
        self.prefix = prefix
        if not isinstance(data, dict):
            raise ConfigError(path, prefix, f"must be a table (got {type(data).__name__})")
        # None: the keys the loader reads, checked by finish() (tables whose keys other work still adds to)
        self._allowed = allowed
        for name in data if allowed is not None else ():  # unknown keys first, worded as the plant and the ground
            if name not in allowed:
                raise self.error(name, f"unknown key (allowed: {', '.join(sorted(allowed))})")
        self._data: dict[str, Any] = data
        self._read: set[str] = set()

    def has(self, name: str) -> bool:
        """Whether the table holds ``name`` (an optional key or table)."""
        return name in self._data

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.key(name), reason)

    def raw(self, name: str) -> Any:
        if name not in self._data:
            near = difflib.get_close_matches(name, [k for k in self._data if k not in self._read], n=1, cutoff=0.8)
            if near and self._allowed is None:  # a table read lazily: the likely typo is named
                raise self.error(near[0], f"unknown key (did you mean {name!r}?)")
            raise self.error(name, "missing")
        self._read.add(name)
        return self._data[name]

    def number(
        self,
        name: str,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
    ) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number (got {type(value).__name__} {value!r})")
        value = toml_float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite (got {value})")
        if gt is not None and not value > gt:
            raise self.error(name, f"must be > {gt} (got {value})")
        if ge is not None and not value >= ge:
            raise self.error(name, f"must be >= {ge} (got {value})")
        if le is not None and not value <= le:
            raise self.error(name, f"must be <= {le} (got {value})")
        return value

    def integer(self, name: str, *, ge: int) -> int:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer (got {type(value).__name__} {value!r})")
        if value < ge:
            raise self.error(name, f"must be >= {ge} (got {value})")
        return value

    def string(self, name: str, *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string (got {type(value).__name__} {value!r})")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)} (got {value!r})")
        if not value.strip():
            raise self.error(name, "must not be empty")
        return value

    def boolean(self, name: str) -> bool:
        value = self.raw(name)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false (got {type(value).__name__} {value!r})")
        return value

    def numbers(self, name: str, *, length: int, gt: float) -> list[float]:
        value = self.raw(name)
        if not isinstance(value, list):
            raise self.error(name, f"must be an array of {length} numbers (got {type(value).__name__})")
        if len(value) != length:
            raise self.error(name, f"must have length {length} (got {len(value)})")
        out: list[float] = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise self.error(name, f"element {i} must be a number (got {type(item).__name__} {item!r})")
            item = toml_float(item)
            if not math.isfinite(item) or not item > gt:
                raise self.error(name, f"element {i} must be finite and > {gt} (got {item})")
            out.append(item)
        return out

    def permutation(self, name: str, items: tuple[str, ...]) -> tuple[str, ...]:
        value = self.raw(name)
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            raise self.error(name, f"must be an array of the strings {', '.join(items)} (got {value!r})")
        if sorted(value) != sorted(items):
            raise self.error(name, f"must list each of {', '.join(items)} once (got {value!r})")
        return tuple(value)

    def less_than(self, low_name: str, low: float, high_name: str, high: float) -> None:
        if not low < high:
            raise self.error(low_name, f"must be < {high_name} (got {low} >= {high})")

    def finish(self) -> None:
        unknown = sorted(set(self._data) - self._read)
        if unknown and self._allowed is None:
            raise self.error(unknown[0], f"unknown key (allowed: {', '.join(sorted(self._read))})")
        if unknown:  # an allowed key the loader did not read: a bug of the loader, not of the file
            raise AssertionError(f"{self.path}: {self.key(unknown[0])} allowed but never read")


def read_toml(path: str | Path, error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """The TOML document of ``path``; ``error`` (a :class:`ConfigError` class) naming the file when it cannot be
    read, is not UTF-8 text or is not TOML."""
    try:
        with open(path, "rb") as stream:
            return tomllib.load(stream)
    except OSError as exc:
        raise error(path, "", f"cannot read file ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:  # TOML is UTF-8 text (tomllib raises this one before parsing)
        raise error(path, "", f"not UTF-8 text ({exc})") from exc
    except ValueError as exc:  # TOMLDecodeError, or a value tomllib cannot convert (an integer of > 4 300 digits)
        raise error(path, "", f"invalid TOML ({exc})") from exc
