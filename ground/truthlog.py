"""The plant's truth log of one flight, read with numpy alone.

It is the plant's own ``truth.npy`` of records and ``truth.json`` of constants (format: sitl/truthlog.py; row k:
state and actuator positions at k dt, command applied during step k), read also when the plant was killed (every
complete record, past the header's row count)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ground.flightlog import AnalysisError, Channels
from plumbing.control_period import CONTROL_PERIOD_S


@dataclass(frozen=True, eq=False)
class TruthLog:
    """The plant's truth log (sitl/truthlog.py keys that the analysis uses)."""

    time_s: np.ndarray              # (K,)
    state: np.ndarray               # (K, 6) [u, w, q, theta, x, z]
    actuator_position: np.ndarray   # (K, 2n)
    actuator_command: np.ndarray    # (K, 2n)
    failure_code: np.ndarray        # (K, 2n)
    u_min: np.ndarray
    u_max: np.ndarray
    rate_limit: np.ndarray


_TRUTH_FIELDS = ("time_s", "state", "actuator_position", "actuator_command", "failure_code")
_TRUTH_CONSTANTS = ("u_min", "u_max", "rate_limit")


def _truth_records(path: Path) -> np.ndarray:
    """Every complete record of the ``.npy`` (its header parsed by numpy; a partial last record ignored)."""
    with open(path, "rb") as stream:
        version = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(stream)
        if len(shape) != 1 or dtype.names is None:
            raise AnalysisError(f"{path}: not a truth log (shape {shape}, dtype {dtype})")
        rows = (os.fstat(stream.fileno()).st_size - stream.tell()) // dtype.itemsize
        return np.fromfile(stream, dtype=dtype, count=rows)


def load_truth(path: str | Path) -> TruthLog:
    """Read the plant's truth log: ``truth.npy`` (records) and the ``truth.json`` beside it (constants).

    Raises
    ------
    AnalysisError
        When a file is missing or unreadable, lacks a field the analysis needs, or the shapes disagree.
    """
    path = Path(path)
    meta_file = path.with_suffix(".json")
    try:
        records = _truth_records(path)
        meta = json.loads(meta_file.read_text())
    except (OSError, ValueError) as exc:
        raise AnalysisError(f"{path}: cannot read the truth log ({exc})") from None
    for key in _TRUTH_FIELDS:
        if key not in records.dtype.names:
            raise AnalysisError(f"{path}: truth log has no {key!r} (fields: {', '.join(records.dtype.names)})")
    for key in _TRUTH_CONSTANTS:
        if not isinstance(meta, dict) or key not in meta:
            raise AnalysisError(f"{meta_file}: truth log constants have no {key!r}")
    truth = TruthLog(**{key: np.array(records[key]) for key in _TRUTH_FIELDS},
                     **{key: np.array(meta[key], dtype=float) for key in _TRUTH_CONSTANTS})
    rows = truth.time_s.shape[0]
    m = truth.u_min.shape[0]
    for key in ("actuator_position", "actuator_command", "failure_code"):
        if getattr(truth, key).shape != (rows, m):
            raise AnalysisError(f"{path}: {key} has shape {getattr(truth, key).shape}, expected {(rows, m)}")
    if truth.state.shape != (rows, 6):
        raise AnalysisError(f"{path}: state has shape {truth.state.shape}, expected {(rows, 6)}")
    return truth


def truth_on_steps(truth: TruthLog, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The truth rows at control steps ``steps``: (K, 6) state (NaN where the truth log has no row) and a mask."""
    truth_step = np.round(truth.time_s / CONTROL_PERIOD_S).astype(np.int64)
    index = {int(k): i for i, k in enumerate(truth_step)}
    out = np.full((steps.size, 6), np.nan)
    found = np.zeros(steps.size, dtype=bool)
    for j, k in enumerate(steps):
        i = index.get(int(k))
        if i is not None:
            out[j] = truth.state[i]
            found[j] = True
    return out, found


def _channels_of_states(state: np.ndarray) -> Channels:
    u, w, q, theta, x, z = (state[:, i] for i in range(6))
    return Channels(x=x, h=-z, vx=u * np.cos(theta) + w * np.sin(theta), vz=w * np.cos(theta) - u * np.sin(theta),
                    theta=theta, q=q)


def truth_channels(truth: TruthLog) -> Channels:
    """The truth state as analysis channels: x, h = -z, inertial vx, vz (eqs 10-11), theta, q."""
    u, w, q, theta, x, z = (truth.state[:, i] for i in range(6))
    return Channels(
        x=x,
        h=-z,
        vx=u * np.cos(theta) + w * np.sin(theta),
        vz=w * np.cos(theta) - u * np.sin(theta),
        theta=theta,
        q=q,
    )
