"""The plant's own truth log: one row per control step, written as ``.npz`` on close.

Row k holds the state and the actuator positions at time k dt (before step k is integrated) and the command
applied during step k (after the plant's clipping), with the failure code of each actuator during step k.
Failures injected before step k are therefore in row k. Use :meth:`TruthLog.record_step` in place of
``plant.step`` to get exactly that, or :meth:`TruthLog.append` with values you captured yourself.

Keys of the file (K rows, n thrusters):

=====================  ============  =====================================================================
key                    shape         meaning
=====================  ============  =====================================================================
time_s                 (K,)          simulation time of the row
state                  (K, 6)        [u, w, q, theta, x, z]
actuator_position      (K, 2n)       measured actuator positions (what the plant reports), ordered as u
actuator_command       (K, 2n)       command applied during the step (clipped into the position limits)
failure_code           (K, 2n) int8  MAVLink FAILURE_TYPE per actuator during the step
actuator_physical      (K, 2n)       physical actuator values the body feels (differ under WRONG / OFF)
u_min, u_max           (2n,)         position limits (N, rad)
rate_limit             (2n,)         rate limits (N/s, rad/s)
position_x_m           (n,)          truth moment arms
thrust_scale           (n,)          truth thrust scales
thruster_names         (n,) str
vehicle_name           () str
=====================  ============  =====================================================================

Rows are appended in memory into preallocated chunks; :meth:`TruthLog.close` writes the file atomically
(a temporary file in the same directory, then a rename), also after a partial run (use it as a context
manager, or call close from the signal handler's path). Strings are stored as numpy unicode arrays, so
``numpy.load`` needs no pickle.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from sitl.config import PlantVehicle
from sitl.plant import CONTROL_PERIOD_S, Plant
from sitl.rigid_body import STATE_SIZE

__all__ = ["TruthLog", "TruthLogData", "load_truth_log", "DEFAULT_CHUNK_ROWS"]

_LOG = logging.getLogger(__name__)
_LOG_FILE_MODE = 0o644
"""Permissions of the written truth log (rw-r--r--), as for any other output file."""

#: Rows per preallocated chunk (about 100 s of flight at 100 Hz).
DEFAULT_CHUNK_ROWS = 10_000


@dataclass
class _Chunk:
    time_s: np.ndarray
    state: np.ndarray
    actuator_position: np.ndarray
    actuator_command: np.ndarray
    failure_code: np.ndarray
    actuator_physical: np.ndarray

    @classmethod
    def allocate(cls, rows: int, m: int) -> _Chunk:
        return cls(np.empty(rows), np.empty((rows, STATE_SIZE)), np.empty((rows, m)), np.empty((rows, m)),
                   np.empty((rows, m), dtype=np.int8), np.empty((rows, m)))


@dataclass(frozen=True, eq=False)
class TruthLogData:
    """A truth log read back by :func:`load_truth_log` (fields as the file's keys)."""

    time_s: np.ndarray
    state: np.ndarray
    actuator_position: np.ndarray
    actuator_command: np.ndarray
    failure_code: np.ndarray
    actuator_physical: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    rate_limit: np.ndarray
    position_x_m: np.ndarray
    thrust_scale: np.ndarray
    thruster_names: tuple[str, ...]
    vehicle_name: str


def _row(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape} (got {array.shape})")
    return array


class TruthLog:
    """Collects one row per control step and writes the ``.npz`` truth log on :meth:`close`.

    Parameters
    ----------
    path
        Output file (written exactly there; by convention ``*.npz``). Its directory must exist.
    vehicle
        The plant's vehicle (limits, names and truth values stored with the rows).
    chunk_rows
        Rows per preallocated chunk.
    """

    def __init__(self, path: str | Path, vehicle: PlantVehicle, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> None:
        if chunk_rows < 1:
            raise ValueError(f"chunk_rows must be >= 1 (got {chunk_rows})")
        self._path = Path(path)
        if not self._path.parent.is_dir():
            raise ValueError(f"truth log directory {self._path.parent} does not exist")
        self._vehicle = vehicle
        self._chunk_rows = int(chunk_rows)
        self._chunks: list[_Chunk] = []
        self._fill = self._chunk_rows  # rows used in the last chunk; "full" forces the first allocation
        self._rows = 0
        self._closed = False

    @property
    def path(self) -> Path:
        """The output file."""
        return self._path

    @property
    def rows(self) -> int:
        """Rows appended so far."""
        return self._rows

    @property
    def closed(self) -> bool:
        """True once the file has been written."""
        return self._closed

    def append(self, time_s: float, state: np.ndarray, actuator_position: np.ndarray,
               actuator_command: np.ndarray, failure_code: np.ndarray,
               actuator_physical: np.ndarray | None = None) -> None:
        """Append one row (module docstring for the meaning); shapes are checked before anything is stored.

        ``actuator_physical`` defaults to ``actuator_position``.
        """
        if self._closed:
            raise RuntimeError(f"truth log {self._path} is closed")
        m = self._vehicle.n_actuators
        time_value = float(time_s)
        state_row = _row("state", state, (STATE_SIZE,))
        position_row = _row("actuator_position", actuator_position, (m,))
        command_row = _row("actuator_command", actuator_command, (m,))
        physical_row = position_row if actuator_physical is None else _row("actuator_physical",
                                                                           actuator_physical, (m,))
        code_row = np.asarray(failure_code)
        if code_row.shape != (m,) or not np.issubdtype(code_row.dtype, np.integer):
            raise ValueError(f"failure_code must be {m} integers (got {code_row!r})")
        if self._fill == self._chunk_rows:
            self._chunks.append(_Chunk.allocate(self._chunk_rows, m))
            self._fill = 0
        chunk = self._chunks[-1]
        i = self._fill
        chunk.time_s[i] = time_value
        chunk.state[i] = state_row
        chunk.actuator_position[i] = position_row
        chunk.actuator_command[i] = command_row
        chunk.failure_code[i] = code_row
        chunk.actuator_physical[i] = physical_row
        self._fill += 1
        self._rows += 1

    def record_step(self, plant: Plant, u_cmd: np.ndarray, dt_s: float = CONTROL_PERIOD_S) -> None:
        """Step the plant and log the row of that step (state before, command applied during it).

        Nothing is logged if the plant refuses the command or the period (ValueError, plant unchanged).
        """
        time_s = plant.time_s
        state = plant.state
        position = plant.actuator_position
        physical = plant.actuator_physical
        code = plant.failure_code
        plant.step(u_cmd, dt_s)
        self.append(time_s, state, position, plant.actuator_command, code, physical)

    def _arrays(self) -> dict[str, np.ndarray]:
        def stacked(field: str) -> np.ndarray:
            if not self._chunks:
                template = getattr(_Chunk.allocate(0, self._vehicle.n_actuators), field)
                return template
            parts = [getattr(chunk, field) for chunk in self._chunks[:-1]]
            parts.append(getattr(self._chunks[-1], field)[: self._fill])
            return np.concatenate(parts, axis=0)

        vehicle = self._vehicle
        return {
            "time_s": stacked("time_s"),
            "state": stacked("state"),
            "actuator_position": stacked("actuator_position"),
            "actuator_command": stacked("actuator_command"),
            "failure_code": stacked("failure_code"),
            "actuator_physical": stacked("actuator_physical"),
            "u_min": np.array(vehicle.u_min),
            "u_max": np.array(vehicle.u_max),
            "rate_limit": np.array(vehicle.rate_limit),
            "position_x_m": np.array(vehicle.position_x_m),
            "thrust_scale": np.array(vehicle.thrust_scale),
            "thruster_names": np.array(vehicle.thruster_names, dtype=str),
            "vehicle_name": np.array(vehicle.name, dtype=str),
        }

    def close(self) -> Path:
        """Write the file atomically (temporary file, then rename); later calls do nothing.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        if self._closed:
            return self._path
        arrays = self._arrays()
        handle, temporary = tempfile.mkstemp(dir=self._path.parent, prefix=f".{self._path.name}.",
                                             suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **arrays)
                stream.flush()
                os.fsync(stream.fileno())
            os.chmod(temporary, _LOG_FILE_MODE)  # mkstemp makes it 0600; a log is for everyone to read
            os.replace(temporary, self._path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        self._closed = True
        self._chunks = []
        _LOG.info("truth log %s: %d rows written", self._path, self._rows)
        return self._path

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def load_truth_log(path: str | Path) -> TruthLogData:
    """Read a truth log written by :class:`TruthLog` (no pickle)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return TruthLogData(
            time_s=data["time_s"],
            state=data["state"],
            actuator_position=data["actuator_position"],
            actuator_command=data["actuator_command"],
            failure_code=data["failure_code"],
            actuator_physical=data["actuator_physical"],
            u_min=data["u_min"],
            u_max=data["u_max"],
            rate_limit=data["rate_limit"],
            position_x_m=data["position_x_m"],
            thrust_scale=data["thrust_scale"],
            thruster_names=tuple(str(name) for name in data["thruster_names"]),
            vehicle_name=str(data["vehicle_name"]),
        )
