"""The plant's own truth log, written as it goes: a ``.npy`` of fixed-size records plus a ``.json`` beside it.

Row k holds the state and the actuator positions at time k dt (before step k is integrated) and the command
applied during step k (after the plant's clipping), with the failure code of each actuator during step k.
Failures injected before step k are therefore in row k. Use :meth:`TruthLog.record_step` in place of
``plant.step`` to get exactly that, or :meth:`TruthLog.append` with values you captured yourself.

Files (``--log DIR/truth.npy``; n thrusters, m = 2n actuators):

``truth.npy``: a NumPy ``.npy`` file (format 1.0) of one structured record per step, fields:

=====================  ============  =====================================================================
field                  shape         meaning
=====================  ============  =====================================================================
time_s                 () f8         simulation time of the row
state                  (6,) f8       [u, w, q, theta, x, z]
actuator_position      (m,) f8       measured actuator positions (what the plant reports), ordered as u
actuator_command       (m,) f8       command applied during the step (clipped into the position limits)
failure_code           (m,) i1       MAVLink FAILURE_TYPE per actuator during the step
actuator_physical      (m,) f8       physical actuator values the body feels (differ under WRONG / OFF)
=====================  ============  =====================================================================

``truth.json`` (written once, atomically, before the first row): ``format`` (``"vtol-sitl-truth"``),
``version`` (1), ``rows_file``, ``dt_s``, ``flush_rows``, ``vehicle_name``, ``thruster_names``, and the
per-actuator ``u_min``, ``u_max`` (N, rad), ``rate_limit`` (N/s, rad/s), per-thruster ``position_x_m``,
``thrust_scale``.

Crash safety. The records are appended to the file every ``flush_rows`` steps (default 50, 0.5 s of simulated
time) and then the ``.npy`` header, which has a fixed length of :data:`HEADER_BYTES`, is rewritten in place with
the row count written so far; :meth:`TruthLog.close` writes the rest and fsyncs. A plant killed at any moment
(even by SIGKILL: the rows are in the kernel's page cache) therefore leaves a file that ``numpy.load`` reads up
to the last flush, and that :func:`load_truth_log` (``numpy.lib.format`` header, then ``numpy.fromfile`` of every
complete record) reads up to the last record written: a partial record at the end is ignored. Nothing but
numpy (and ``json`` for the constants) is needed to read either. A failed write (disk full) raises
:class:`TruthLogError` naming the file; the rows flushed before it stay readable.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

from sitl.config import PlantVehicle
from sitl.link import STEP_S
from sitl.rigid_body import STATE_SIZE

if TYPE_CHECKING:  # the physics imports scipy and numba; the log needs only its interface
    from sitl.plant import Plant

__all__ = ["TruthLog", "TruthLogData", "TruthLogError", "load_truth_log", "read_records", "record_dtype", "meta_path",
           "DEFAULT_FLUSH_ROWS", "HEADER_BYTES", "FORMAT_NAME", "FORMAT_VERSION"]

_LOG = logging.getLogger(__name__)
_LOG_FILE_MODE = 0o644
"""Permissions of the written files (rw-r--r--), as for any other output file."""
_PRIVATE_FILE_MODE = 0o600
"""Permissions of a signed run's files (rw-------)."""

#: Records buffered in memory before they are appended to the file (0.5 s of flight at 100 Hz).
DEFAULT_FLUSH_ROWS = 50
#: Length of the .npy preamble (magic, version, header length, header dict, padding): fixed, so the row count
#: can be rewritten in place; a multiple of 64 as the .npy format asks.
HEADER_BYTES = 512
FORMAT_NAME = "vtol-sitl-truth"
FORMAT_VERSION = 1
_MAGIC = b"\x93NUMPY\x01\x00"
_PREFIX_BYTES = len(_MAGIC) + 2  # magic, version and the little-endian uint16 header length


class TruthLogError(OSError):
    """The truth log could not be written (the message names the file and the reason)."""


def record_dtype(n_actuators: int) -> np.dtype:
    """The structured dtype of one row (module docstring) for ``n_actuators`` = 2n actuators."""
    m = int(n_actuators)
    return np.dtype([("time_s", "<f8"), ("state", "<f8", (STATE_SIZE,)), ("actuator_position", "<f8", (m,)),
                     ("actuator_command", "<f8", (m,)), ("failure_code", "i1", (m,)),
                     ("actuator_physical", "<f8", (m,))])


def meta_path(path: str | Path) -> Path:
    """The ``.json`` of constants beside the records file ``path`` (``truth.npy`` -> ``truth.json``)."""
    return Path(path).with_suffix(".json")


def _header(dtype: np.dtype, rows: int) -> bytes:
    """The .npy format 1.0 preamble for ``rows`` records, padded with spaces to exactly HEADER_BYTES."""
    text = "{'descr': %r, 'fortran_order': False, 'shape': (%d,), }" % (np.lib.format.dtype_to_descr(dtype), rows)
    room = HEADER_BYTES - _PREFIX_BYTES - 1  # the header ends with a newline
    if len(text) > room:
        raise ValueError(f"truth log header needs {len(text)} bytes, more than the {room} reserved")
    body = (text + " " * (room - len(text)) + "\n").encode("latin1")
    return _MAGIC + len(body).to_bytes(2, "little") + body


@dataclass(frozen=True, eq=False)
class TruthLogData:
    """A truth log read back by :func:`load_truth_log` (fields as the record fields and the constants)."""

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
    """Streams one record per control step into the ``.npy`` truth log (module docstring for the format).

    The file and its ``.json`` are created at once (an existing file is replaced).

    Parameters
    ----------
    path
        Records file, ``*.npy``; its directory must exist. The constants go to :func:`meta_path` of it.
    vehicle
        The plant's vehicle (limits, names and truth values stored in the ``.json``).
    flush_rows
        Records buffered before each append to the file (and header rewrite).

    Raises
    ------
    ValueError
        A missing directory, a name not ending in ``.npy``, or ``flush_rows`` < 1.
    TruthLogError
        The files cannot be created.
    """

    def __init__(self, path: str | Path, vehicle: PlantVehicle, flush_rows: int = DEFAULT_FLUSH_ROWS,
                 private: bool = False) -> None:
        if flush_rows < 1:
            raise ValueError(f"flush_rows must be >= 1 (got {flush_rows})")
        self._path = Path(path)
        self._mode = _PRIVATE_FILE_MODE if private else _LOG_FILE_MODE  # private: a signed run's (owner only)
        if self._path.suffix != ".npy":
            raise ValueError(f"truth log {self._path} must end in .npy")
        if not self._path.parent.is_dir():
            raise ValueError(f"truth log directory {self._path.parent} does not exist")
        self._vehicle = vehicle
        self._dtype = record_dtype(vehicle.n_actuators)
        self._buffer = np.zeros(int(flush_rows), dtype=self._dtype)
        # Field views of the buffer: a row goes in as plain ndarray assignments (a record's own fields are slower).
        self._time_s, self._state, self._position, self._command, self._code, self._physical = (
            self._buffer[name] for name in self._dtype.names)
        self._fill = 0
        self._rows = 0          # rows appended (buffered or written)
        self._rows_written = 0  # rows in the file and in its header
        self._closed = False
        self._failed = False
        self._write_meta(int(flush_rows))
        try:
            self._fd = os.open(self._path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, self._mode)
        except OSError as exc:
            raise self._error(exc) from exc
        try:
            os.fchmod(self._fd, self._mode)  # whatever the umask: a log is for everyone to read, a signed one not
            self._write_all(_header(self._dtype, 0))
        except OSError as exc:
            os.close(self._fd)
            raise self._error(exc) from exc

    path = property(attrgetter("_path"), doc="The records file.")
    rows = property(attrgetter("_rows"), doc="Rows appended so far.")
    rows_written = property(attrgetter("_rows_written"), doc="Rows in the file (what ``numpy.load`` reads now).")
    closed = property(attrgetter("_closed"), doc="True once the file is complete and closed.")

    def _error(self, exc: OSError, path: Path | None = None) -> TruthLogError:
        target = self._path if path is None else path
        return TruthLogError(exc.errno, f"cannot write the truth log {target}: {exc.strerror or exc}")

    def _write_meta(self, flush_rows: int) -> None:
        vehicle = self._vehicle
        meta = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "rows_file": self._path.name,
            "dt_s": STEP_S,
            "flush_rows": flush_rows,
            "vehicle_name": vehicle.name,
            "thruster_names": list(vehicle.thruster_names),
            "u_min": [float(v) for v in vehicle.u_min],
            "u_max": [float(v) for v in vehicle.u_max],
            "rate_limit": [float(v) for v in vehicle.rate_limit],
            "position_x_m": [float(v) for v in vehicle.position_x_m],
            "thrust_scale": [float(v) for v in vehicle.thrust_scale],
        }
        target = meta_path(self._path)
        temporary = target.with_name(f".{target.name}.tmp")
        try:
            temporary.write_text(json.dumps(meta, indent=1) + "\n")
            os.chmod(temporary, self._mode)
            os.replace(temporary, target)
        except OSError as exc:
            temporary.unlink(missing_ok=True)
            raise self._error(exc, target) from exc

    def _write_all(self, data: bytes, offset: int | None = None) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view) if offset is None else os.pwrite(self._fd, view, offset)
            if offset is not None:
                offset += written
            view = view[written:]

    def append(self, time_s: float, state: np.ndarray, actuator_position: np.ndarray,
               actuator_command: np.ndarray, failure_code: np.ndarray,
               actuator_physical: np.ndarray | None = None) -> None:
        """Append one row (module docstring for the meaning); shapes are checked before anything is stored.

        ``actuator_physical`` defaults to ``actuator_position``.

        Raises
        ------
        TruthLogError
            The buffered rows could not be written (disk full, ...); the file keeps the rows before them.
        """
        if self._closed or self._failed:
            raise RuntimeError(f"truth log {self._path} is closed")
        m = self._vehicle.n_actuators
        time_value = float(time_s)
        state_row = _row("state", state, (STATE_SIZE,))
        position_row = _row("actuator_position", actuator_position, (m,))
        command_row = _row("actuator_command", actuator_command, (m,))
        physical_row = position_row if actuator_physical is None else _row("actuator_physical",
                                                                           actuator_physical, (m,))
        code_row = np.asarray(failure_code)
        if code_row.shape != (m,) or code_row.dtype.kind not in "iu":  # signed or unsigned integers
            raise ValueError(f"failure_code must be {m} integers (got {code_row!r})")
        i = self._fill
        self._time_s[i] = time_value
        self._state[i] = state_row
        self._position[i] = position_row
        self._command[i] = command_row
        self._code[i] = code_row
        self._physical[i] = physical_row
        self._fill += 1
        self._rows += 1
        if self._fill == self._buffer.shape[0]:
            self.flush()

    def flush(self) -> None:
        """Append the buffered rows to the file, then rewrite the header with the new row count.

        Raises
        ------
        TruthLogError
            A write failed; later appends are refused, the file keeps the rows written before.
        """
        if self._closed or self._failed or self._fill == 0:
            return
        try:
            self._write_all(self._buffer[: self._fill].tobytes())
            self._rows_written += self._fill
            self._fill = 0
            self._write_all(_header(self._dtype, self._rows_written), offset=0)
        except OSError as exc:
            self._failed = True
            raise self._error(exc) from exc

    def record_step(self, plant: Plant, u_cmd: np.ndarray, dt_s: float = STEP_S) -> None:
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

    def close(self) -> Path:
        """Write the buffered rows, fsync and close; later calls do nothing.

        After a failed write it only closes the file (the rows written before the failure stay readable).

        Returns
        -------
        pathlib.Path
            The records file.

        Raises
        ------
        TruthLogError
            The last rows could not be written.
        """
        if self._closed:
            return self._path
        try:
            if not self._failed:
                self.flush()
                try:
                    os.fsync(self._fd)
                except OSError as exc:
                    raise self._error(exc) from exc
        finally:
            self._closed = True
            os.close(self._fd)
        _LOG.info("truth log %s: %d rows written", self._path, self._rows_written)
        return self._path

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def read_records(path: str | Path) -> np.ndarray:
    """Every complete record of a ``.npy`` records file, also past its header's row count (a crashed writer).

    Plain numpy: the header is parsed by ``numpy.lib.format``, the records by ``numpy.fromfile``; a partial
    record at the end of the file is ignored.
    """
    with open(path, "rb") as stream:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(stream)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(stream)
        if len(shape) != 1 or dtype.names is None:
            raise ValueError(f"{path}: not a truth log (shape {shape}, dtype {dtype})")
        available = (os.fstat(stream.fileno()).st_size - stream.tell()) // dtype.itemsize
        return np.fromfile(stream, dtype=dtype, count=available)


def load_truth_log(path: str | Path) -> TruthLogData:
    """Read a truth log written by :class:`TruthLog` (the ``.npy`` and its ``.json``; no pickle)."""
    records = read_records(path)
    meta = json.loads(meta_path(path).read_text())
    if not isinstance(meta, dict) or "format" not in meta or meta["format"] != FORMAT_NAME:
        raise ValueError(f"{meta_path(path)}: not a truth log description (no format {FORMAT_NAME!r})")
    return TruthLogData(
        time_s=np.array(records["time_s"]),
        state=np.array(records["state"]),
        actuator_position=np.array(records["actuator_position"]),
        actuator_command=np.array(records["actuator_command"]),
        failure_code=np.array(records["failure_code"]),
        actuator_physical=np.array(records["actuator_physical"]),
        u_min=np.array(meta["u_min"], dtype=float),
        u_max=np.array(meta["u_max"], dtype=float),
        rate_limit=np.array(meta["rate_limit"], dtype=float),
        position_x_m=np.array(meta["position_x_m"], dtype=float),
        thrust_scale=np.array(meta["thrust_scale"], dtype=float),
        thruster_names=tuple(str(name) for name in meta["thruster_names"]),
        vehicle_name=str(meta["vehicle_name"]),
    )
