"""The tlog of one flight (FCS -> ground telemetry, docs/architecture.md §5) decoded into per-step arrays.

Every array is keyed by the control step k = FCS time / 10 ms (every telemetry time field carries FCS time, which
in lockstep is simulation time)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ground.acm import Acm, ModeEvent, PositionEvent, VelocityEvent
from ground.link_messages import StatusTextAssembler
from plumbing.control_period import CONTROL_PERIOD_S  # one telemetry sample per control step
from plumbing.dialect import mavlink2
from ground.tlog_columns import payload_dtype, read_source

FCS_SYSID = 1
FCS_COMPID = 1

CHANNELS = ("x", "h", "vx", "vz", "theta", "q")
CHANNEL_UNITS = {"x": "m", "h": "m", "vx": "m/s", "vz": "m/s", "theta": "deg", "q": "deg/s"}
# Display scale from SI (rad -> deg for the angular channels).
CHANNEL_SCALE = {"x": 1.0, "h": 1.0, "vx": 1.0, "vz": 1.0, "theta": 180.0 / math.pi, "q": 180.0 / math.pi}

_ID = {
    "ACTUATOR_OUTPUT_STATUS": mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    "DEBUG_VECT": mavlink2.MAVLINK_MSG_ID_DEBUG_VECT,
    "NAMED_VALUE_INT": mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT,
    "NAMED_VALUE_FLOAT": mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "POSITION_TARGET_LOCAL_NED": mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "ATTITUDE_TARGET": mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "STATUSTEXT": mavlink2.MAVLINK_MSG_ID_STATUSTEXT,
    "ODOMETRY": mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    "DEBUG_FLOAT_ARRAY": mavlink2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
}
_WANTED_IDS = frozenset(_ID.values())
#: The estimator's states as the analysis compares them (the FCS's EKF_COV covers these, in this order).
ESTIMATION_STATES = ("x", "h", "u", "w", "theta", "q")


class AnalysisError(ValueError):
    """The logs cannot be analysed (e.g. no actuator telemetry at all)."""


# ---------------------------------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class Channels:
    """The tracked channels (SI; inertial NED velocities), each (K,)."""

    x: np.ndarray
    h: np.ndarray
    vx: np.ndarray
    vz: np.ndarray
    theta: np.ndarray
    q: np.ndarray

    def __getitem__(self, channel: str) -> np.ndarray:
        if channel not in CHANNELS:
            raise KeyError(f"unknown channel {channel!r} (known: {', '.join(CHANNELS)})")
        return getattr(self, channel)


@dataclass(frozen=True, eq=False)
class EstimateLog:
    """The FCS's estimate per step (NaN where missing): values (K, 6) and covariance (K, 6, 6) over
    :data:`ESTIMATION_STATES`, and the cumulative count of rejected innovations (K,) (-1 missing)."""

    value: np.ndarray
    covariance: np.ndarray
    rejected: np.ndarray


@dataclass(frozen=True, eq=False)
class FlightLog:
    """Per-step telemetry from a tlog (NaN or -1 where a sample is missing). Arrays are (K,) unless noted."""

    step: np.ndarray          # int64 control-step index k (FCS time / 10 ms), strictly increasing
    t_s: np.ndarray           # k * dt
    u_cmd: np.ndarray         # (K, 2n) commanded actuators, SI (ACTUATOR_OUTPUT_STATUS)
    tau_c: np.ndarray         # (K, 3) demanded [F_X, F_Z, M] (DEBUG_VECT TAU_C)
    tau_a: np.ndarray         # (K, 3) achieved through the onboard model (DEBUG_VECT TAU_A)
    ca_iter: np.ndarray       # int, -1 missing
    ca_iterl: np.ndarray      # int, -1 missing (strict priority: iterations per level, 8 bits each)
    ca_wset: np.ndarray       # int, -1 missing
    ca_wrate: np.ndarray      # int, -1 missing
    ca_wsetc: np.ndarray      # int, -1 missing (CA1's cartesian working set; other methods send none)
    ca_conv: np.ndarray       # int, -1 missing
    faults: np.ndarray        # int, -1 missing
    tau_u: np.ndarray         # (K, 3) unallocated wrench tau_c - tau_achieved (DEBUG_VECT TAU_U), NaN missing
    tau_l: np.ndarray         # (K, 3) achieved through the linearisation at u_model (DEBUG_VECT TAU_L), NaN missing
    ca_scale: np.ndarray      # largest attainable scaling of the demand increment (NAMED_VALUE_FLOAT CA_SCALE), NaN
    ca_attn: np.ndarray       # int, 1 the demand increment was attainable, 0 not, -1 missing (CA_ATTN)
    actual: Channels = field(repr=False)       # actual values (SI)
    reference: Channels = field(repr=False)    # references (SI), NaN where not tracked (type_mask ignore bits)
    statustexts: tuple[str, ...] = ()
    lost_packets: int = 0
    out_of_order_packets: int = 0
    duplicate_steps: int = 0
    estimate: EstimateLog | None = None   # None unless the FCS sent ODOMETRY with EKF_COV

    @property
    def n_actuators(self) -> int:
        """2n."""
        return int(self.u_cmd.shape[1])

    @property
    def missing_steps(self) -> int:
        """Control steps between the first and the last sample that have no ACTUATOR_OUTPUT_STATUS."""
        if self.step.size == 0:
            return 0
        return int(self.step[-1] - self.step[0] + 1 - self.step.size)


# ---------------------------------------------------------------------------------------------- tlog decoding
def read_flight_log(path: str | Path, n_actuators: int) -> FlightLog:
    """Decode the FCS telemetry of a tlog into per-step arrays.

    Only packets from the FCS (sysid 1, compid 1) are used, decoded by message id at once
    (:mod:`ground.tlog_columns`; a packet with a bad CRC is left out); lost packets are counted from their
    sequence gaps. A step seen twice (a resent state answered again) keeps its first sample of every message
    (per name), and its second ACTUATOR_OUTPUT_STATUS counts a duplicate.

    Raises
    ------
    AnalysisError
        When the tlog has no ACTUATOR_OUTPUT_STATUS from the FCS.
    """
    source = read_source(path, FCS_SYSID, FCS_COMPID, _WANTED_IDS)
    columns = source.columns
    status = columns.get(_ID["ACTUATOR_OUTPUT_STATUS"])
    if status is None or status.size == 0:
        raise AnalysisError(f"{path}: no ACTUATOR_OUTPUT_STATUS from the FCS (sysid 1, compid 1) in the tlog")
    keys = _steps_us(status["time_usec"])
    steps, first = np.unique(keys, return_index=True)  # sorted steps, each one's first sample
    duplicates = int(keys.size - steps.size)
    size = steps.size

    def place(keys: np.ndarray, values: np.ndarray, fill: float | int) -> np.ndarray:
        """``values`` (one row per sample) on the steps: the first sample of each step, ``fill`` where none."""
        out = np.full((size, *values.shape[1:]), fill, dtype=values.dtype if values.dtype.kind == "i" else float)
        unique, at = np.unique(keys, return_index=True)
        row = np.searchsorted(steps, unique)
        known = row < size
        known[known] = steps[row[known]] == unique[known]
        out[row[known]] = values[at[known]]
        return out

    def of(kind: str) -> np.ndarray:
        return columns.get(_ID[kind], np.zeros(0, dtype=payload_dtype(_ID[kind])))

    def named(kind: str, name: str) -> np.ndarray:
        rows = of(kind)
        return rows[rows["name"] == name.encode("ascii")]

    def vector(name: str) -> np.ndarray:
        rows = named("DEBUG_VECT", name)
        return place(_steps_us(rows["time_usec"]), np.stack([rows["x"], rows["y"], rows["z"]], axis=1), math.nan)

    def integers(name: str) -> np.ndarray:
        rows = named("NAMED_VALUE_INT", name)
        return place(_steps_ms(rows["time_boot_ms"]), rows["value"].astype(np.int64), -1)

    att = of("ATTITUDE")
    att_a = place(_steps_ms(att["time_boot_ms"]), np.stack([att["pitch"], att["pitchspeed"]], axis=1), math.nan)
    pos = of("LOCAL_POSITION_NED")
    pos_a = place(_steps_ms(pos["time_boot_ms"]), np.stack([pos["x"], pos["z"], pos["vx"], pos["vz"]], axis=1),
                  math.nan)
    target = of("POSITION_TARGET_LOCAL_NED")
    mask = target["type_mask"]
    ignored = [mask & bit != 0 for bit in (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE,
                                             mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE,
                                             mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE,
                                             mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE)]
    pos_r = place(_steps_ms(target["time_boot_ms"]),
                  np.stack([np.where(skip, math.nan, target[name].astype(float))
                            for skip, name in zip(ignored, ("x", "z", "vx", "vz"))], axis=1), math.nan)
    att_target = of("ATTITUDE_TARGET")
    rate_ignored = att_target["type_mask"] & mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE != 0
    att_r = place(_steps_ms(att_target["time_boot_ms"]),
                  np.stack([_pitch_of(att_target["q"]),
                            np.where(rate_ignored, math.nan, att_target["body_pitch_rate"].astype(float))], axis=1),
                  math.nan)
    scale = named("NAMED_VALUE_FLOAT", "CA_SCALE")
    estimate = None
    odometry = of("ODOMETRY")
    ekf_cov = named("DEBUG_FLOAT_ARRAY", "EKF_COV")
    if odometry.size and ekf_cov.size:
        value = place(_steps_us(odometry["time_usec"]),
                      np.stack([odometry["x"], -odometry["z"].astype(float), odometry["vx"], odometry["vz"],
                                _pitch_of(odometry["q"]), odometry["pitchspeed"]], axis=1), math.nan)
        upper = place(_steps_us(ekf_cov["time_usec"]), ekf_cov["data"][:, :21], math.nan)
        rows, cols = np.triu_indices(6)
        cov = np.full((size, 6, 6), np.nan)
        cov[:, rows, cols] = upper
        cov[:, cols, rows] = upper
        estimate = EstimateLog(value=value, covariance=cov, rejected=integers("EKF_REJ"))
    assembler = StatusTextAssembler()
    texts = [whole for row in _statustexts(of("STATUSTEXT"))
             if (whole := assembler.add((FCS_SYSID, FCS_COMPID), row)) is not None]
    actual = Channels(x=pos_a[:, 0], h=-pos_a[:, 1], vx=pos_a[:, 2], vz=pos_a[:, 3],
                      theta=att_a[:, 0], q=att_a[:, 1])
    reference = Channels(x=pos_r[:, 0], h=-pos_r[:, 1], vx=pos_r[:, 2], vz=pos_r[:, 3],
                         theta=att_r[:, 0], q=att_r[:, 1])
    return FlightLog(
        step=steps,
        t_s=steps * CONTROL_PERIOD_S,
        u_cmd=status["actuator"][first, :n_actuators].astype(float),
        tau_c=vector("TAU_C"),
        tau_a=vector("TAU_A"),
        ca_iter=integers("CA_ITER"),
        ca_iterl=integers("CA_ITERL"),
        ca_wset=integers("CA_WSET"),
        ca_wrate=integers("CA_WRATE"),
        ca_wsetc=integers("CA_WSETC"),
        ca_conv=integers("CA_CONV"),
        faults=integers("FAULTS"),
        tau_u=vector("TAU_U"),
        tau_l=vector("TAU_L"),
        ca_scale=place(_steps_ms(scale["time_boot_ms"]), scale["value"].astype(float), math.nan),
        ca_attn=integers("CA_ATTN"),
        actual=actual,
        reference=reference,
        statustexts=tuple(texts),
        lost_packets=source.lost,
        out_of_order_packets=source.out_of_order,
        duplicate_steps=duplicates,
        estimate=estimate,
    )


def velocity_mode_mask(acm: Acm, t_s: np.ndarray) -> np.ndarray:
    """True where the ACM has the FCS in velocity mode (from its events: velocity setpoints and mode events switch
    to velocity mode, position setpoints back to position mode; the FCS starts in position mode)."""
    t_s = np.asarray(t_s, dtype=float)
    mask = np.zeros(t_s.shape, dtype=bool)
    for event in acm.events:
        if isinstance(event, VelocityEvent) or (isinstance(event, ModeEvent) and event.mode == 1):
            mask[t_s >= event.t_s - 1e-9] = True
        elif isinstance(event, PositionEvent) or (isinstance(event, ModeEvent) and event.mode == 0):
            mask[t_s >= event.t_s - 1e-9] = False
    return mask


def mask_untracked_references(flight: FlightLog, acm: Acm) -> FlightLog:
    """The flight log with the x and h references blanked (NaN) while in velocity mode, where the FCS tracks
    velocity and flight-path angle, not position (§2.2.1)."""
    velocity = velocity_mode_mask(acm, flight.t_s)
    ref = flight.reference
    blank = lambda values: np.where(velocity, np.nan, values)  # noqa: E731
    reference = Channels(x=blank(ref.x), h=blank(ref.h), vx=ref.vx, vz=ref.vz, theta=ref.theta, q=ref.q)
    return dataclasses.replace(flight, reference=reference)


def _steps_us(time_usec: np.ndarray) -> np.ndarray:
    """Control steps of microsecond stamps, rounded to the nearest (half to even, as Python's round)."""
    return np.rint(time_usec.astype(float) / (CONTROL_PERIOD_S * 1e6)).astype(np.int64)


def _steps_ms(time_boot_ms: np.ndarray) -> np.ndarray:
    return np.rint(time_boot_ms.astype(float) / (CONTROL_PERIOD_S * 1e3)).astype(np.int64)


def _pitch_of(q: np.ndarray) -> np.ndarray:
    """Pitch of (w, x, y, z) quaternions about the body y axis only: 2 atan2(q_y, q_w) (math.atan2 per row)."""
    return np.array([2.0 * math.atan2(y, w) for w, y in zip(q[:, 0].tolist(), q[:, 2].tolist())], dtype=float)


def _statustexts(rows: np.ndarray) -> list[SimpleNamespace]:
    return [SimpleNamespace(text=bytes(row["text"]), id=int(row["id"]), chunk_seq=int(row["chunk_seq"]))
            for row in rows]
