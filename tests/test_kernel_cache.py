"""plumbing/kernel_cache.py: numba's disk cache keyed on every project file a kernel's code reaches
(docs/decisions/solver.md SOL-18).

numba stamps a cached kernel with its own file only, so a kernel that calls a helper from another file ran the
helper's old code from the cache after an edit of the helper alone. Here a kernel and its helper live in two files
of a package in a temporary directory, compiled in fresh processes with the project's locator (rooted there): an
edit of the helper's file alone must give the new result, an unchanged tree must load from the cache.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from plumbing import compiled

ROOT = Path(__file__).resolve().parents[1]

DRIVER = textwrap.dedent("""
    import json, sys
    from numba.core import config
    config.CACHE_LOCATOR_CLASSES = "kc_pkg.locators.TmpLocator"
    import numba
    from numba.extending import register_jitable
    import kc_pkg.helper as helper
    register_jitable(helper.shifted)
    import kc_pkg.kern as kern
    dispatcher = numba.njit(cache=True)(kern.kernel)
    print(json.dumps({"value": dispatcher(1.0), "hits": sum(dispatcher.stats.cache_hits.values()),
                      "misses": sum(dispatcher.stats.cache_misses.values())}))
""")


def _package(tmp_path: Path, shift: float) -> None:
    pkg = tmp_path / "kc_pkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text(f"def shifted(x):\n    return x + {shift!r}\n")
    (pkg / "kern.py").write_text("from kc_pkg.helper import shifted\n\n\ndef kernel(x):\n    return 2.0 * shifted(x)\n")
    (pkg / "locators.py").write_text(
        "from pathlib import Path\nfrom plumbing.kernel_cache import DependentInTreeLocator\n\n\n"
        "class TmpLocator(DependentInTreeLocator):\n    root = Path(__file__).resolve().parents[1]\n")


def _run(tmp_path: Path) -> dict[str, float]:
    done = subprocess.run([sys.executable, "-c", DRIVER], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin",
                               "PYTHONDONTWRITEBYTECODE": "1"})
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not compiled.enabled(), reason="numba is not installed or is disabled")
def test_an_edit_of_a_helper_file_alone_compiles_the_kernel_afresh(tmp_path: Path) -> None:
    _package(tmp_path, 1.0)
    first = _run(tmp_path)
    assert first == {"value": 4.0, "hits": 0, "misses": 1}
    assert _run(tmp_path) == {"value": 4.0, "hits": 1, "misses": 0}  # unchanged: loaded from the cache
    (tmp_path / "kc_pkg" / "helper.py").write_text("def shifted(x):\n    return x + 2.0\n")  # kern.py untouched
    assert _run(tmp_path) == {"value": 6.0, "hits": 0, "misses": 1}  # numba's own stamp alone: 4.0, stale


def test_the_dependencies_of_the_flight_kernels_are_found() -> None:
    from fcs.allocation import kernels, wls
    from plumbing.kernel_cache import source_files

    def names(func: object) -> list[str]:
        return [str(Path(p).relative_to(ROOT)) for p in source_files(func)]

    assert names(kernels.prepare_kernel) == ["fcs/allocation/kernels.py", "fcs/allocation/zonotope_kernels.py",
                                             "plumbing/compiled.py"]  # scaling_kernel, new_floats
    assert names(wls._wls_kernel) == ["fcs/allocation/wls.py", "plumbing/compiled.py"]


@pytest.mark.skipif(not compiled.enabled(), reason="numba is not installed or is disabled")
def test_the_flight_kernels_are_cached_through_the_project_locators() -> None:
    from fcs.allocation import kernels
    from plumbing.kernel_cache import DependentInTreeLocator, DependentUserProvidedLocator

    locator = kernels.load()["prepare_kernel"]._cache._impl.locator  # numba's: the locator the dispatcher chose
    assert isinstance(locator, (DependentInTreeLocator, DependentUserProvidedLocator))
    own, dependencies = locator.get_source_stamp()
    assert [name for name, _ in dependencies] == ["fcs/allocation/zonotope_kernels.py", "plumbing/compiled.py"]
