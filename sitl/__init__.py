"""Plant process: the 3-DoF planar VTOL with second-order actuators, limits and injectable failures."""
