"""The FCS's configuration as its unit tests share it: the paper vehicle and configs/fcs.toml, read once.

The objects are frozen (read-only arrays), so one reading serves every test of the session.
"""

from __future__ import annotations

import pytest

from fcs.config import EstimationSettings, FcsConfig, VehicleConfig, load_fcs, load_vehicle
from tests.paths import FCS_TOML, PAPER_TOML


@pytest.fixture(scope="session")
def vehicle() -> VehicleConfig:
    """The paper's vehicle as the FCS reads it (a test module may override it, e.g. to parametrize)."""
    return load_vehicle(PAPER_TOML)


@pytest.fixture(scope="session")
def fcs_settings() -> FcsConfig:
    """configs/fcs.toml."""
    return load_fcs(FCS_TOML)


@pytest.fixture(scope="session")
def estimation(fcs_settings: FcsConfig) -> EstimationSettings:
    """configs/fcs.toml's [estimation] table (the EKF's noise model)."""
    assert fcs_settings.estimation is not None
    return fcs_settings.estimation
