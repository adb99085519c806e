"""The repository's files that the tests read, named once for every test directory."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
FCS_TOML = CONFIGS / "fcs.toml"
PAPER_TOML = CONFIGS / "vehicles" / "paper.toml"
SIX_FAN_TOML = CONFIGS / "vehicles" / "six_fan.toml"


def vehicle_toml(name: str) -> Path:
    """``configs/vehicles/<name>.toml``."""
    return CONFIGS / "vehicles" / f"{name}.toml"
