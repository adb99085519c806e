"""TOML documents for the config-reader tests: read a file, change it, write it back (tomli_w, the writer the
campaign planner uses), so each test states only its edit."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, Callable

import pytest
import tomli_w

from plumbing.tables import ConfigError


def read_toml(path: Path) -> dict[str, Any]:
    """The document of a TOML file."""
    with open(path, "rb") as stream:
        return tomllib.load(stream)


def write_toml(tmp_path: Path, document: dict[str, Any], name: str = "x.toml") -> Path:
    """``document`` written to ``tmp_path / name``; the path."""
    path = tmp_path / name
    path.write_text(tomli_w.dumps(document))
    return path


def mutated(path: Path, edit: Callable[[dict[str, Any]], object]) -> dict[str, Any]:
    """The document of ``path`` (a deep copy) after ``edit`` changed it in place."""
    document = copy.deepcopy(read_toml(path))
    edit(document)
    return document


def expect_config_error(loader: Callable[[Path], object], path: Path, key: str, fragment: str) -> ConfigError:
    """The :class:`ConfigError` ``loader(path)`` raises, checked to name ``path`` and ``key`` and to give a reason
    containing ``fragment``, worded ``<path>: <key>: <reason>`` (``<path>: <reason>`` when ``key`` is empty)."""
    with pytest.raises(ConfigError) as info:
        loader(path)
    error = info.value
    assert error.path == str(path)
    assert error.key == key
    assert fragment in error.reason, error.reason
    assert str(error) == (f"{path}: {key}: {error.reason}" if key else f"{path}: {error.reason}")
    return error
