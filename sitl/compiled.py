"""Optional compiled kernels for the plant (numba): one source, compiled when numba is there, plain Python otherwise.

The plant's counterpart of ``fcs/compiled.py`` (the packages never import one another; docs/decisions/solver.md
SOL-6): a kernel is written once in the subset of Python that numba compiles and CPython runs
alike; :func:`compiled` returns its numba dispatcher (``cache=True``, imported and loaded on first use) or None,
and the caller then runs the function itself. ``VTOL_NO_NUMBA=1`` (or ``NUMBA_DISABLE_JIT=1``) forces the
interpreted path.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any

__all__ = ["compiled", "enabled"]

_cache: dict[Callable[..., Any], Any] = {}


def enabled() -> bool:
    """True when kernels are compiled: numba is installed and neither disable variable is set."""
    for name in ("VTOL_NO_NUMBA", "NUMBA_DISABLE_JIT"):
        if os.environ.get(name, "") not in ("", "0"):
            return False
    return _numba_installed()


@functools.cache
def _numba_installed() -> bool:
    """Whether numba can be imported (looked up once per process: a look-up costs microseconds, every step asks)."""
    return importlib.util.find_spec("numba") is not None


def compiled(func: Callable[..., Any], *helpers: Callable[..., Any]) -> Any:
    """The numba dispatcher of ``func`` (its ``helpers`` compiled with it), or None on the interpreted path."""
    if not enabled():
        return None
    if func not in _cache:
        from numba.extending import register_jitable

        import numba

        for helper in helpers:
            register_jitable(helper)
        _cache[func] = numba.njit(cache=True)(func)
    return _cache[func]
