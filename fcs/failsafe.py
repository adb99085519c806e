"""The FCS's failsafes: what it does by itself when the ground or the pilot's command cannot be trusted.

Two of them (the README's "Failsafes" lists them all, with the plant-side guards):

- **Forced disarm only while armed.** Every flight starts airborne (1000 m), so MAV_CMD_COMPONENT_ARM_DISARM
  with param1 = 0 is refused (MAV_RESULT_DENIED, STATUSTEXT) while armed unless param2 = :data:`FORCE_DISARM_MAGIC`
  (21196, the MAVLink convention for a forced disarm). A forced disarm ramps every thrust down to 0 at its rate
  limit, tilts held; the armed bit of HIL_ACTUATOR_CONTROLS stays set until every thrust command is 0, because the
  plant zeroes the thrust the moment the bit clears (that jump would be a rate violation). See
  :meth:`fcs.control_step.ControlStep.begin_disarm`.
- **Ground-link loss** (:class:`GroundLinkWatchdog`): after a ground HEARTBEAT has been heard, no HEARTBEAT for
  ``FS_GCS_TIMEOUT_S`` (a parameter, default :data:`DEFAULT_GCS_TIMEOUT_S`) on the FCS's monotonic clock raises
  GROUND_LINK_LOST. In real time, if no uploaded setpoint is still waiting for its effect time, the FCS then holds
  position at the state of the next step (fault bit FAILSAFE_HOLD, STATUSTEXT); the link coming back clears
  GROUND_LINK_LOST but not the hold, which ends when the ground sends a new setpoint. In lockstep only the flag
  is raised: lockstep commands never depend on the wall clock (docs/decisions/fcs-loop.md FCS-18).

This module holds the decision logic, free of I/O and of any clock of its own (times are passed in), so it is
tested with a fake clock.
"""

from __future__ import annotations

import enum
import math

__all__ = ["FORCE_DISARM_MAGIC", "DEFAULT_GCS_TIMEOUT_S", "LinkChange", "GroundLinkWatchdog"]

FORCE_DISARM_MAGIC = 21196.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm (MAVLink convention)."""

DEFAULT_GCS_TIMEOUT_S = 5.0
"""Default of FS_GCS_TIMEOUT_S: ground silence after which the link counts as lost."""


class LinkChange(enum.Enum):
    """What :meth:`GroundLinkWatchdog.check` saw change."""

    LOST = "lost"
    BACK = "back"


class GroundLinkWatchdog:
    """Ground-link loss: silent for ``timeout_s`` after at least one ground HEARTBEAT.

    Parameters
    ----------
    timeout_s
        Silence (seconds of the caller's monotonic clock) after which the link is lost; > 0 and finite.
    """

    def __init__(self, timeout_s: float = DEFAULT_GCS_TIMEOUT_S) -> None:
        self._timeout_s = DEFAULT_GCS_TIMEOUT_S
        self.timeout_s = timeout_s
        self._last_heartbeat_s: float | None = None
        self._lost = False

    @property
    def timeout_s(self) -> float:
        """The silence that counts as a loss (FS_GCS_TIMEOUT_S)."""
        return self._timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"FS_GCS_TIMEOUT_S must be a finite number > 0 s (got {value})")
        self._timeout_s = float(value)

    @property
    def heard(self) -> bool:
        """Whether a ground HEARTBEAT has ever been heard."""
        return self._last_heartbeat_s is not None

    @property
    def lost(self) -> bool:
        """Whether the link is lost now (as of the last :meth:`check`)."""
        return self._lost

    def heartbeat(self, now_s: float) -> LinkChange | None:
        """A ground HEARTBEAT at ``now_s``: BACK if the link was lost, else None."""
        self._last_heartbeat_s = now_s
        if self._lost:
            self._lost = False
            return LinkChange.BACK
        return None

    def silence_s(self, now_s: float) -> float:
        """Seconds since the last ground HEARTBEAT (0 before the first)."""
        return 0.0 if self._last_heartbeat_s is None else now_s - self._last_heartbeat_s

    def check(self, now_s: float) -> LinkChange | None:
        """LOST the first time the silence exceeds the timeout (never before a HEARTBEAT was heard), else None."""
        if self._lost or self._last_heartbeat_s is None:
            return None
        if now_s - self._last_heartbeat_s > self._timeout_s:
            self._lost = True
            return LinkChange.LOST
        return None
