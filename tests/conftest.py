"""Session set-up shared by every test directory."""

from __future__ import annotations

import pytest

from fcs.allocation import wls
from sitl import rigid_body


@pytest.fixture(scope="session", autouse=True)
def _kernels_loaded() -> None:
    """Load (on a fresh checkout: compile and cache) the compiled kernels once, before any test starts a process."""
    wls.warm_up()
    rigid_body.warm_up()
