"""Optional compiled kernels (numba) of the FCS and the plant: one source, compiled when numba is there, plain Python
otherwise.

A kernel is written once, in the subset of Python that numba compiles and CPython runs alike: scalar loops
over indexable sequences, ``math`` functions, and work arrays from :func:`new_floats` / :func:`new_signs` /
:func:`new_indices` (Python lists when interpreted, numpy arrays when compiled). The pure-Python path calls
the function itself (on lists); the compiled path calls :func:`compile_kernel`'s dispatcher (on arrays).
Both run the same algorithm, so the tests hold them to the same oracles and to each other. :func:`compiled` is the
plant's form of the same: the dispatcher of a kernel and the helpers it calls, built once, or None on the
interpreted path (the caller then runs the function itself).

numba is imported lazily, on the first :func:`compile_kernel` call, and compiled code is cached on disk
(``cache=True``: numba's own cache next to the module, or ``NUMBA_CACHE_DIR``), stamped with every project file the
kernel's code reaches (:mod:`plumbing.kernel_cache`). Set ``VTOL_NO_NUMBA=1``
(or numba's own ``NUMBA_DISABLE_JIT=1``) to run the pure-Python path; it also runs when numba is missing.
See docs/decisions/solver.md SOL-10.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any

__all__ = ["compile_kernel", "compiled", "enabled", "jitable", "new_floats", "new_indices", "new_signs"]

_DISABLE_ENV = "VTOL_NO_NUMBA"


def enabled() -> bool:
    """True when kernels are compiled: numba is installed and neither disable variable is set (read at each call)."""
    if os.environ.get(_DISABLE_ENV, "") not in ("", "0") or os.environ.get("NUMBA_DISABLE_JIT", "") not in ("", "0"):
        return False
    return _numba_installed()


@functools.cache
def _numba_installed() -> bool:
    """Whether numba can be imported (looked up once per process: a look-up costs microseconds, the plant asks every
    step)."""
    return importlib.util.find_spec("numba") is not None


def new_floats(n: int) -> list[float]:
    """``n`` zeros to work in (a list here; ``np.zeros(n)`` in compiled code)."""
    return [0.0] * n


def new_signs(n: int) -> list[int]:
    """``n`` small-integer zeros (-1/0/+1 flags; ``np.zeros(n, np.int8)`` in compiled code)."""
    return [0] * n


def new_indices(n: int) -> list[int]:
    """``n`` index zeros (``np.zeros(n, np.int64)`` in compiled code)."""
    return [0] * n


_HELPERS: list[Callable[..., Any]] = []
_registered = False


def jitable(func: Callable[..., Any]) -> Callable[..., Any]:
    """Mark ``func`` as a helper that compiled kernels call (registered with numba when it is loaded)."""
    _HELPERS.append(func)
    return func


def _register() -> None:
    """Teach numba the work-array constructors (once) and every :func:`jitable` helper (each once); key its disk
    cache on every project file a kernel reaches (:mod:`plumbing.kernel_cache`)."""
    global _registered
    from numba.extending import register_jitable

    if not _registered:
        from plumbing import kernel_cache

        kernel_cache.install()
        _register_overloads()
        _registered = True
    while _HELPERS:
        register_jitable(_HELPERS.pop(0))


def _register_overloads() -> None:
    import numpy as np
    from numba.extending import overload

    @overload(new_floats)
    def _new_floats(n):  # type: ignore[no-untyped-def]
        return lambda n: np.zeros(n)

    @overload(new_signs)
    def _new_signs(n):  # type: ignore[no-untyped-def]
        return lambda n: np.zeros(n, np.int8)

    @overload(new_indices)
    def _new_indices(n):  # type: ignore[no-untyped-def]
        return lambda n: np.zeros(n, np.int64)


def compile_kernel(func: Callable[..., Any]) -> Any:
    """The numba dispatcher of ``func`` (``cache=True``: specialisations are loaded from numba's disk cache).

    The caller specialises it by calling it once with the argument types it will use, then may close it
    with ``disable_compile()``. Raises ImportError when numba is not installed; call only when
    :func:`enabled` is true.
    """
    import numba

    _register()
    return numba.njit(cache=True, nogil=True)(func)


_dispatchers: dict[Callable[..., Any], Any] = {}  # kernel -> its dispatcher, built once per process by compiled()


def compiled(func: Callable[..., Any], *helpers: Callable[..., Any]) -> Any:
    """The numba dispatcher of ``func`` (its ``helpers`` registered with it; built once, then the same), or None on
    the interpreted path (:func:`enabled` false: the caller runs ``func`` itself)."""
    if not enabled():
        return None
    if func not in _dispatchers:
        for helper in helpers:
            jitable(helper)
        _dispatchers[func] = compile_kernel(func)
    return _dispatchers[func]
