"""Optional compiled kernels (numba): one source, compiled when numba is there, plain Python otherwise.

A kernel is written once, in the subset of Python that numba compiles and CPython runs alike: scalar loops
over indexable sequences, ``math`` functions, and work arrays from :func:`new_floats` / :func:`new_signs` /
:func:`new_indices` (Python lists when interpreted, numpy arrays when compiled). The pure-Python path calls
the function itself (on lists); the compiled path calls :func:`compile_kernel`'s dispatcher (on arrays).
Both run the same algorithm, so the tests hold them to the same oracles and to each other.

numba is imported lazily, on the first :func:`compile_kernel` call, and compiled code is cached on disk
(``cache=True``: numba's own cache next to the module, or ``NUMBA_CACHE_DIR``). Set ``VTOL_NO_NUMBA=1``
(or numba's own ``NUMBA_DISABLE_JIT=1``) to run the pure-Python path; it also runs when numba is missing.
See docs/decisions/solver.md SOL-6.
"""

from __future__ import annotations

import importlib.util
import math
import os
from collections.abc import Callable
from fractions import Fraction
from typing import Any

__all__ = ["compile_kernel", "enabled", "fma", "hypot", "jitable", "new_floats", "new_indices", "new_signs"]

_DISABLE_ENV = "VTOL_NO_NUMBA"


def enabled() -> bool:
    """True when kernels are compiled: numba is installed and neither disable variable is set."""
    if os.environ.get(_DISABLE_ENV, "") not in ("", "0") or os.environ.get("NUMBA_DISABLE_JIT", "") not in ("", "0"):
        return False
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


def fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once (IEEE 754 fusedMultiplyAdd; the hardware instruction in compiled code).

    BLAS dot products (numpy's ``x @ y`` on float64 vectors) accumulate with it, so a kernel that must give
    numpy's bits for a dot product chains ``acc = fma(x_i, y_i, acc)`` from ``acc = 0.0``. Here, interpreted,
    it is computed exactly with fractions (slow, exact); non-finite operands follow plain float arithmetic.
    """
    if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
        return float(Fraction(a) * Fraction(b) + Fraction(c))
    return a * b + c


def hypot(a: float, b: float) -> float:
    """``sqrt(a^2 + b^2)`` as the C library computes it (numpy's ``np.hypot`` and numba's ``math.hypot``; CPython's
    own ``math.hypot`` rounds differently in about 1 case in 100)."""
    import numpy as np

    return float(np.hypot(a, b))


_HELPERS: list[Callable[..., Any]] = []
_registered = False


def jitable(func: Callable[..., Any]) -> Callable[..., Any]:
    """Mark ``func`` as a helper that compiled kernels call (registered with numba when it is loaded)."""
    _HELPERS.append(func)
    return func


def _register() -> None:
    """Teach numba the work-array constructors and fma (once) and every :func:`jitable` helper (each once)."""
    global _registered
    from numba.extending import register_jitable

    if not _registered:
        _register_overloads()
        _registered = True
    while _HELPERS:
        register_jitable(_HELPERS.pop(0))


def _register_overloads() -> None:
    import numpy as np
    from numba.core import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def _fused_multiply_add(typingctx, a, b, c):  # type: ignore[no-untyped-def]
        signature = types.float64(types.float64, types.float64, types.float64)

        def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
            return builder.fma(*args)  # llvm.fma.f64: one rounding, the FMA instruction where the CPU has it

        return signature, codegen

    @overload(fma)
    def _fma(a, b, c):  # type: ignore[no-untyped-def]
        return lambda a, b, c: _fused_multiply_add(float(a), float(b), float(c))

    @overload(hypot)
    def _hypot(a, b):  # type: ignore[no-untyped-def]
        return lambda a, b: math.hypot(a, b)  # the C library's hypot in compiled code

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
