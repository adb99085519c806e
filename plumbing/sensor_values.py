"""The sensor values the plant sends and the FCS reads (HIL_SENSOR, HIL_GPS; docs/architecture.md §5).

One home for both ends: the IMU sample, the GPS fix and the wire protocol's fixed GPS origin (x north, y east,
altitude 0 m at h = 0; flat earth with :data:`EARTH_RADIUS_M`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EARTH_RADIUS_M", "GPS_ORIGIN_LAT_DEG", "GPS_ORIGIN_LON_DEG", "GpsFix", "ImuSample", "north_m_of_latitude"]

#: Fixed GPS origin and the earth radius of the flat-earth conversion: part of the wire protocol.
GPS_ORIGIN_LAT_DEG = 47.397742
GPS_ORIGIN_LON_DEG = 8.545594
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class ImuSample:
    """Specific force along body x and z (m/s^2, FRD, gravity removed) and the pitch rate (rad/s); the plant's
    samples include noise and bias."""

    f_x_m_per_s2: float
    f_z_m_per_s2: float
    q_rad_per_s: float


@dataclass(frozen=True)
class GpsFix:
    """A GPS fix valid at ``time_usec``: local north and altitude (m), NED velocity north and down (m/s)."""

    time_usec: int
    north_m: float
    altitude_m: float
    v_north_m_per_s: float
    v_down_m_per_s: float

    def latitude_deg(self) -> float:
        """Latitude of the fix about the fixed origin (flat earth)."""
        return GPS_ORIGIN_LAT_DEG + math.degrees(self.north_m / EARTH_RADIUS_M)


def north_m_of_latitude(latitude_deg: float) -> float:
    """Local north (m) of a latitude about the fixed origin (flat earth; the inverse of :meth:`GpsFix.latitude_deg`)."""
    return math.radians(latitude_deg - GPS_ORIGIN_LAT_DEG) * EARTH_RADIUS_M
