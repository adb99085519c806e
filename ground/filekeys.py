"""What the ground's file readers (ACM and vehicle files, campaign files) share: the error that names the file, the
key and the reason, and the checks that are worded alike in every file (TOML, unknown key, missing table or key,
integer, range), so each reader states only what is its own."""

from __future__ import annotations

import tomllib
from pathlib import Path

__all__ = ["FileKeyError", "FileKeys", "not_a_file"]


def not_a_file(path: Path) -> str | None:
    """Why ``path`` cannot be read as a file, as a message names it (``no such file PATH``, ``PATH is a directory,
    not a file``), or None when it is a file."""
    if path.is_file():
        return None
    return f"{path} is a directory, not a file" if path.is_dir() else f"no such file {path}"


class FileKeyError(ValueError):
    """An invalid ground-side file (ACM, vehicle, campaign): the message names the file, the key and the reason."""

    def __init__(self, path: str | Path, key: str, reason: str) -> None:
        where = f"{path}: {key}" if key else str(path)
        super().__init__(f"{where}: {reason}")
        self.path = str(path)
        self.key = key
        self.reason = reason


class FileKeys:
    """Checked access to the tables of one file; every problem raises ``error`` (a :class:`FileKeyError` class)
    with the file, the full key (``event[2].h_m``) and the reason.

    Parameters
    ----------
    path
        The file.
    error
        The reader's error class (``AcmError``, ``CampaignError``).
    """

    def __init__(self, path: Path, error: type[FileKeyError]) -> None:
        self.path = path
        self.error = error

    def fail(self, key: str, reason: str) -> FileKeyError:
        """The error to raise for ``key`` (full key; empty: the file as a whole)."""
        return self.error(self.path, key, reason)

    def read(self) -> dict:
        """The file's TOML document."""
        try:
            with open(self.path, "rb") as handle:
                return tomllib.load(handle)
        except FileNotFoundError:
            raise self.fail("", "no such file") from None
        except IsADirectoryError:
            raise self.fail("", "is a directory, not a file") from None
        except OSError as exc:
            raise self.fail("", f"cannot read: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:  # TOML is UTF-8 text (tomllib raises this one before parsing)
            raise self.fail("", f"not UTF-8 text: {exc}") from None
        except ValueError as exc:  # TOMLDecodeError, or a value tomllib cannot convert (an integer of > 4 300 digits)
            raise self.fail("", f"invalid TOML: {exc}") from None

    def document(self, top_keys: set[str], head: str, head_keys: set[str]) -> tuple[dict, dict]:
        """The file's document, with only ``top_keys`` at the top, and its ``[head]`` table, which must be there
        with only ``head_keys``."""
        doc = self.read()
        self.only(doc, "", top_keys)
        table = self.table(doc, head)
        self.only(table, head, head_keys)
        return doc, table

    def only(self, table: dict, where: str, allowed: set[str]) -> None:
        """Every key of ``table`` (the table at ``where``; empty: the top level) is one of ``allowed``."""
        for key in table:
            if key not in allowed:
                full = f"{where}.{key}" if where else key
                raise self.fail(full, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def checked_table(self, value: object, where: str, allowed: set[str]) -> dict:
        """``value``, the table at ``where``: it must be a table, with no key outside ``allowed``."""
        if not isinstance(value, dict):
            raise self.fail(where, "must be a table")
        self.only(value, where, allowed)
        return value

    def table(self, doc: dict, key: str) -> dict:
        """The top-level table ``[key]``, which must be there."""
        if key not in doc or not isinstance(doc[key], dict):
            raise self.fail(key, f"missing [{key}] table")
        return doc[key]

    def present(self, table: dict, full_key: str, key: str) -> object:
        """``table[key]``, which must be there."""
        if key not in table:
            raise self.fail(full_key, "missing key")
        return table[key]

    def integer(self, full_key: str, value: object) -> int:
        """``value``, which must be an integer (a bool is not)."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(full_key, f"must be an integer (got {value!r})")
        return value

    def in_range(self, full_key: str, value: float, low: float, high: float, *, low_open: bool = False) -> float:
        """``value``, which must lie in ``[low, high]`` (``(low, high]`` when ``low_open``)."""
        too_low = value <= low if low_open else value < low
        if too_low or value > high:
            bracket = "(" if low_open else "["
            raise self.fail(full_key, f"must be in {bracket}{low:g}, {high:g}] (got {value:g})")
        return value
