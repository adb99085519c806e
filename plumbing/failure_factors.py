"""The factor of an actuator failure (MAV_CMD_INJECT_FAILURE's param4) as the plant takes it: written once for the
plant, which applies it, and the ground station, which checks a failure before it sends one (ACM files, ``vtol-gcs
fail inject``).

- WRONG: the thrust's effectiveness factor, in ``[0, WRONG_FACTOR_MAX]`` (0: no thrust; 1: healthy);
- SLOW: the rate limit's factor, in ``(0, SLOW_FACTOR_MAX]`` (0 would be a stuck actuator, which STUCK is).

A GPS failure's factor is a north offset in metres instead, whose bounds each side sets for itself (the plant
refuses beyond +-1e5 m, an ACM beyond +-1e4 m).
"""

from __future__ import annotations

__all__ = ["WRONG_FACTOR_MAX", "SLOW_FACTOR_MAX"]

WRONG_FACTOR_MAX = 2.0
"""Largest WRONG effectiveness factor (smallest: 0)."""

SLOW_FACTOR_MAX = 1.0
"""Largest SLOW rate-limit factor (above 0, which is excluded)."""
