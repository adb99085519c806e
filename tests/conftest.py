"""Session set-up shared by every test directory."""

from __future__ import annotations

import pytest

from fcs.allocation.wls import warm_up


@pytest.fixture(scope="session", autouse=True)
def _solver_kernel_loaded() -> None:
    """Load (on a fresh checkout: compile and cache) the WLS kernel once, before any test starts an FCS process."""
    warm_up()
