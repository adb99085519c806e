"""MAVLink for the FCS: the one module that fixes the dialect (MAVLink 2, common; DESIGN §5).

Every other fcs module takes ``mavlink2`` from here. The FCS encodes and decodes with the dialect module
directly and does not use ``mavutil``, so nothing here depends on the ``MAVLINK20`` environment variable.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["mavlink2"]
