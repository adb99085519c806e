"""numba's disk cache, keyed on every project source file a compiled kernel's code reaches.

numba stamps a cached kernel with its own source file only: a kernel that calls a helper from another file (say
``fcs/allocation/kernels.py``'s ``prepare_kernel`` calling ``zonotope_kernels.scaling_kernel``) was loaded from the
cache unchanged after an edit of the helper's file alone, and ran the old helper (docs/decisions/solver.md SOL-18).
The locators here stamp a kernel with its own file's and with the contents of every file of this repository whose
functions its code names, followed transitively through the globals and closure cells of those functions; an edit
of any of them misses the cache and compiles afresh. They are numba's own two source-file locators
(``NUMBA_CACHE_DIR``, else ``__pycache__`` next to the module) with that stamp, installed through numba's
``CACHE_LOCATOR_CLASSES`` setting by :func:`install` unless the user has set it.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import types
from pathlib import Path
from typing import Any, Iterator

from numba.core import config
from numba.core.caching import InTreeCacheLocator, UserProvidedCacheLocator

__all__ = ["DependentInTreeLocator", "DependentUserProvidedLocator", "install", "source_files"]

_REPO_ROOT = Path(__file__).resolve().parents[1]
# numba's other locators, after ours, by the names its setting resolves in numba.core.caching
_FALLBACK = ("UserWideCacheLocator", "IPythonCacheLocator", "ZipCacheLocator")


def source_files(py_func: Any, root: Path = _REPO_ROOT) -> tuple[str, ...]:
    """The files below ``root`` (this repository) that ``py_func``'s code comes from: its own, and those of every
    function (or numba dispatcher) that a global name or a closure cell of it, or of those functions, refers to;
    sorted."""
    files: set[str] = set()
    seen: set[int] = set()
    pending = [py_func]
    while pending:
        item = pending.pop()
        func = getattr(item, "py_func", item)  # a numba dispatcher: its Python function
        if not isinstance(func, types.FunctionType) or id(func) in seen:
            continue
        seen.add(id(func))
        path = _project_file(func, root)
        if path is None:  # numpy's, the standard library's: not this project's to change
            continue
        files.add(path)
        pending.extend(func.__globals__[name] for name in _names(func.__code__) if name in func.__globals__)
        for cell in func.__closure__ or ():
            try:
                pending.append(cell.cell_contents)
            except ValueError:  # an empty cell
                continue
    return tuple(sorted(files))


def _names(code: types.CodeType) -> Iterator[str]:
    """The global names ``code`` and the code objects nested in it use."""
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _names(const)


def _project_file(func: types.FunctionType, root: Path) -> str | None:
    try:
        path = Path(inspect.getfile(func)).resolve()
    except (TypeError, OSError):
        return None
    return str(path) if path.is_relative_to(root) and path.suffix == ".py" else None


@functools.lru_cache(maxsize=None)
def _digest(path: str, mtime_ns: int, size: int) -> bytes:
    """SHA-256 of the file's contents (as numba stamps its own file), once per version of it in a process."""
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).digest()


def _file_stamp(path: str) -> bytes:
    st = os.stat(path)
    return _digest(path, st.st_mtime_ns, st.st_size)


class _DependencyStamp:
    """numba's stamp of the kernel's own file, with the digests of the other files below ``root`` its code
    reaches."""

    root: Path = _REPO_ROOT

    def __init__(self, py_func: Any, py_file: str) -> None:
        super().__init__(py_func, py_file)  # type: ignore[call-arg]
        own = str(Path(py_file).resolve())
        self._dependencies = tuple(path for path in source_files(py_func, self.root) if path != own)

    def get_source_stamp(self) -> Any:
        own = super().get_source_stamp()  # type: ignore[misc]
        return own, tuple((os.path.relpath(path, self.root), _file_stamp(path)) for path in self._dependencies)


class DependentUserProvidedLocator(_DependencyStamp, UserProvidedCacheLocator):
    """numba's ``NUMBA_CACHE_DIR`` locator, stamped with the kernel's dependencies."""


class DependentInTreeLocator(_DependencyStamp, InTreeCacheLocator):
    """numba's ``__pycache__`` locator, stamped with the kernel's dependencies."""


def install() -> None:
    """Make the dispatchers created from now on use these locators (numba's ``CACHE_LOCATOR_CLASSES``), unless the
    user has chosen locators of their own (``NUMBA_CACHE_LOCATOR_CLASSES``)."""
    ours = ",".join((*(f"{__name__}.{cls.__name__}" for cls in (DependentUserProvidedLocator, DependentInTreeLocator)),
                     *_FALLBACK))
    if not config.CACHE_LOCATOR_CLASSES:
        config.CACHE_LOCATOR_CLASSES = ours
