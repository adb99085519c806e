"""What the FCS has to send that no request asked for: fault changes and notices for the ground, commands
for the plant.

The commander, the parameters and the control step all write here; the link drains it after each request
and each step. Fault changes are turned into STATUSTEXTs in the order they happened, ahead of any text written
after them, so the ground reads cause before consequence.
"""

from __future__ import annotations

from fcs.faults import FaultRegister, Severity
from fcs.mavlink.telemetry import GroundMessage, PlantCommand, StatusText

__all__ = ["Outbox"]


class Outbox:
    """Ground messages and plant commands waiting to be sent.

    Parameters
    ----------
    faults
        The FCS's fault register; its changes become STATUSTEXTs here.
    """

    def __init__(self, faults: FaultRegister) -> None:
        self._faults = faults
        self._ground: list[GroundMessage] = []
        self._plant: list[PlantCommand] = []

    def text(self, severity: Severity, text: str) -> None:
        """Queue a STATUSTEXT (after the fault changes that came before it)."""
        self._collect_fault_texts()
        self._ground.append(StatusText(int(severity), text))

    def to_plant(self, command: PlantCommand) -> None:
        """Queue a command for the plant (a forwarded failure injection)."""
        self._plant.append(command)

    def drain_ground(self) -> list[GroundMessage]:
        """Messages for the ground produced since the last call (fault changes first, in order)."""
        self._collect_fault_texts()
        out, self._ground = self._ground, []
        return out

    def drain_plant(self) -> list[PlantCommand]:
        """Commands for the plant produced since the last call."""
        out, self._plant = self._plant, []
        return out

    def _collect_fault_texts(self) -> None:
        for change in self._faults.drain_changes():
            self._ground.append(StatusText(int(change.severity), change.text()))
