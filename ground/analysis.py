"""Analysis of one flight: the tlog's telemetry and the plant's truth log -> the Table 5 summary.

The tlog (FCS -> ground telemetry, docs/architecture.md §5) is decoded into per-step arrays keyed by the control
step k = FCS time / 10 ms (every telemetry time field carries FCS time, which in lockstep is simulation time).
The truth log is the plant's own ``truth.npy`` of records and ``truth.json`` of constants (format: sitl/truthlog.py;
row k: state and actuator positions at k dt, command applied during step k), read with numpy alone, also when the
plant was killed (every complete record, past the header's row count). From both:

- tracking error per channel (x, h, vx, vz inertial NED; theta, q): RMS and peak of reference - actual;
- constraints activated (CA_WSET / CA_WRATE: which T_i / Gamma_i, position or rate bound, upper or lower);
- maximum CA iterations (CA_ITER);
- constraint violations, counted both from the commands in the tlog (ACTUATOR_OUTPUT_STATUS) and from the
  plant's truth log (commands applied and actual positions): position below u_min or above u_max, and rate
  |u_k - u_{k-1}| above rate dt (times the number of steps between two samples when telemetry was lost);
- the moment-priority check: while saturated, |M_c - M_achieved| (DEBUG_VECT TAU_C / TAU_A), split by whether
  the demanded moment alone was attainable within this step's position and rate bounds;
- lost packets (MAVLink sequence gaps) and missing steps;
- the final-state check against the ACM's [final] targets;
- when the FCS flew on its estimator (ODOMETRY with covariances and DEBUG_FLOAT_ARRAY ``EKF_COV`` in the tlog) and
  a truth log exists: estimate - truth per state (RMS, peak), the NEES on [x, h, u, w, theta, q] against the
  two-sided 95 % chi-square(6) bounds, and the innovations the FCS rejected (NAMED_VALUE_INT ``EKF_REJ``).

Whenever a truth log exists, tracking is judged against the truth (the plant's state), not the FCS's telemetry
(which carries its estimate when it runs one).

Float32 tolerance. The tlog's commands are float32 (ACTUATOR_OUTPUT_STATUS) and the plant's commands went
through float32 normalised controls (HIL_ACTUATOR_CONTROLS), so a value exactly on a bound can read up to one
float32 rounding beyond it and a difference up to two. A violation is counted only beyond
``float32_tolerance`` = 2 max(ulp32(max(|u_min|, |u_max|)), eps32 (u_max - u_min) / 2) + 1e-9 per actuator:
about 9.5e-7 N for a 5.7 N thrust and 2.7e-7 rad for a -30..100 deg tilt, five orders of magnitude below one
step's rate allowance (0.04 N, 5.2e-3 rad).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ground.acm import (
    Acm,
    FinalTarget,
    ModeEvent,
    PositionEvent,
    VelocityEvent,
)
from ground.constraints import ConstraintActivation, constraints_activated, working_set_status
from ground.decode import PacketDecoder
from ground.link import StatusTextAssembler
from plumbing.dialect import mavlink2
from plumbing.vehicle import VehicleFile as VehicleLimits
from ground.tlog import SequenceTracker, iter_tlog

CONTROL_PERIOD_S = 0.01          # DESIGN §2: 100 Hz; one telemetry sample per control step
FCS_SYSID = 1
FCS_COMPID = 1
EPS32 = float(np.finfo(np.float32).eps)
AT_BOUND_TOL = 1e-9              # docs/architecture.md §3: "at a bound" within 1e-9
ATTAINABLE_MARGIN_NM = 1e-6      # the moment demand must lie this far inside the attainable range
ACTUATOR_FAILED_BIT0 = 16        # docs/architecture.md §6: bit 16 + i = actuator i failed

CHANNELS = ("x", "h", "vx", "vz", "theta", "q")
CHANNEL_UNITS = {"x": "m", "h": "m", "vx": "m/s", "vz": "m/s", "theta": "deg", "q": "deg/s"}
# Display scale from SI (rad -> deg for the angular channels).
CHANNEL_SCALE = {"x": 1.0, "h": 1.0, "vx": 1.0, "vz": 1.0, "theta": 180.0 / math.pi, "q": 180.0 / math.pi}

_ID = {
    "ACTUATOR_OUTPUT_STATUS": mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
    "DEBUG_VECT": mavlink2.MAVLINK_MSG_ID_DEBUG_VECT,
    "NAMED_VALUE_INT": mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "POSITION_TARGET_LOCAL_NED": mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "ATTITUDE_TARGET": mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "STATUSTEXT": mavlink2.MAVLINK_MSG_ID_STATUSTEXT,
    "ODOMETRY": mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    "DEBUG_FLOAT_ARRAY": mavlink2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
}
_WANTED_IDS = frozenset(_ID.values())
_INT_NAMES = ("CA_ITER", "CA_ITERL", "CA_WSET", "CA_WRATE", "CA_WSETC", "CA_CONV", "FAULTS", "EKF_REJ")
#: The estimator's states as the analysis compares them (the FCS's EKF_COV covers these, in this order).
ESTIMATION_STATES = ("x", "h", "u", "w", "theta", "q")
ESTIMATION_UNITS = {"x": "m", "h": "m", "u": "m/s", "w": "m/s", "theta": "rad", "q": "rad/s"}
#: Two-sided 95 % bounds of chi-square with 6 degrees of freedom.
NEES_BOUNDS = (1.24, 14.45)


# docs/architecture.md §6 (fcs/faults.py is the one definition; the ground knows it from the contract only).
FAULT_NAMES = {
    0: "DEADLINE_OVERRUN",
    1: "CA_ITER_LIMIT",
    2: "CA_SATURATED",
    3: "CA_PROJECTED",
    4: "STATE_STALE",
    5: "GROUND_LINK_LOST",
    6: "SETPOINT_REJECTED",
    7: "NONFINITE_GUARDED",
    8: "COMMAND_LIMITED",
    9: "ESTIMATE_REJECTED",
    10: "FAILSAFE_HOLD",
    11: "DISARMING",
}


def decode_faults(bits: int) -> list[str]:
    """Names of the FAULTS bits set (bit 16 + i: ACTUATOR_i_FAILED; unknown bits as BIT_k)."""
    bits = int(bits) & 0xFFFFFFFF  # NAMED_VALUE_INT carries the pattern as a signed int32
    names = []
    for bit in range(32):
        if bits & (1 << bit):
            if bit in FAULT_NAMES:
                names.append(FAULT_NAMES[bit])
            elif bit >= ACTUATOR_FAILED_BIT0:
                names.append(f"ACTUATOR_{bit - ACTUATOR_FAILED_BIT0}_FAILED")
            else:
                names.append(f"BIT_{bit}")
    return names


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


# ---------------------------------------------------------------------------------------------- tlog decoding
def read_flight_log(path: str | Path, n_actuators: int) -> FlightLog:
    """Decode the FCS telemetry of a tlog into per-step arrays.

    Only packets from the FCS (sysid 1, compid 1) are used; lost packets are counted from their sequence gaps.
    A step seen twice (a resent state answered again) keeps its first sample and counts a duplicate.

    Raises
    ------
    AnalysisError
        When the tlog has no ACTUATOR_OUTPUT_STATUS from the FCS.
    """
    decoder = PacketDecoder()  # fields as named tuples: no pymavlink message object per packet
    seq = SequenceTracker()
    u_cmd: dict[int, np.ndarray] = {}
    tau: dict[str, dict[int, tuple[float, float, float]]] = {"TAU_C": {}, "TAU_A": {}}
    ints: dict[str, dict[int, int]] = {name: {} for name in _INT_NAMES}
    att: dict[int, tuple[float, float]] = {}
    pos: dict[int, tuple[float, float, float, float]] = {}
    pos_ref: dict[int, tuple[float, float, float, float]] = {}
    att_ref: dict[int, tuple[float, float]] = {}
    texts: list[str] = []
    odometry: dict[int, tuple[float, ...]] = {}
    ekf_cov: dict[int, tuple[float, ...]] = {}
    assembler = StatusTextAssembler()
    duplicates = 0
    for record in iter_tlog(path):
        header = record.header
        if header.sysid != FCS_SYSID or header.compid != FCS_COMPID:
            continue
        seq.observe(header.sysid, header.compid, header.seq)
        if header.msgid not in _WANTED_IDS:
            continue
        msg = decoder.decode(record.packet)
        if msg is None:  # a corrupt packet (bad CRC) is skipped
            continue
        kind = msg.get_type()
        if kind == "ACTUATOR_OUTPUT_STATUS":
            k = _step_us(msg.time_usec)
            if k in u_cmd:
                duplicates += 1
                continue
            u_cmd[k] = np.array(msg.actuator[:n_actuators], dtype=float)
        elif kind == "DEBUG_VECT":
            name = _text(msg.name)
            if name in tau:
                tau[name].setdefault(_step_us(msg.time_usec), (msg.x, msg.y, msg.z))
        elif kind == "NAMED_VALUE_INT":
            name = _text(msg.name)
            if name in ints:
                ints[name].setdefault(_step_ms(msg.time_boot_ms), int(msg.value))
        elif kind == "ATTITUDE":
            att.setdefault(_step_ms(msg.time_boot_ms), (msg.pitch, msg.pitchspeed))
        elif kind == "LOCAL_POSITION_NED":
            pos.setdefault(_step_ms(msg.time_boot_ms), (msg.x, msg.z, msg.vx, msg.vz))
        elif kind == "POSITION_TARGET_LOCAL_NED":
            mask = int(msg.type_mask)
            pos_ref.setdefault(
                _step_ms(msg.time_boot_ms),
                (
                    math.nan if mask & mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE else msg.x,
                    math.nan if mask & mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE else msg.z,
                    math.nan if mask & mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE else msg.vx,
                    math.nan if mask & mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE else msg.vz,
                ),
            )
        elif kind == "ATTITUDE_TARGET":
            q = msg.q
            theta_ref = 2.0 * math.atan2(q[2], q[0])
            mask = int(msg.type_mask)
            rate_ignored = mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            att_ref.setdefault(_step_ms(msg.time_boot_ms),
                               (theta_ref, math.nan if rate_ignored else msg.body_pitch_rate))
        elif kind == "ODOMETRY":
            q = msg.q
            odometry.setdefault(_step_us(msg.time_usec), (msg.x, -msg.z, msg.vx, msg.vz,
                                                         2.0 * math.atan2(q[2], q[0]), msg.pitchspeed))
        elif kind == "DEBUG_FLOAT_ARRAY":
            if _text(msg.name) == "EKF_COV":
                ekf_cov.setdefault(_step_us(msg.time_usec), tuple(msg.data[:21]))
        elif kind == "STATUSTEXT":
            whole = assembler.add((header.sysid, header.compid), msg)
            if whole is not None:
                texts.append(whole)
    if not u_cmd:
        raise AnalysisError(f"{path}: no ACTUATOR_OUTPUT_STATUS from the FCS (sysid 1, compid 1) in the tlog")
    steps = np.array(sorted(u_cmd), dtype=np.int64)
    k_index = {int(k): i for i, k in enumerate(steps)}
    size = steps.size

    def floats(source: dict[int, tuple], width: int) -> np.ndarray:
        out = np.full((size, width), np.nan)
        for k, value in source.items():
            if k in k_index:
                out[k_index[k]] = value
        return out

    def integers(source: dict[int, int]) -> np.ndarray:
        out = np.full(size, -1, dtype=np.int64)
        for k, value in source.items():
            if k in k_index:
                out[k_index[k]] = value
        return out

    estimate = None
    if odometry and ekf_cov:
        value = floats(odometry, 6)
        upper = floats(ekf_cov, 21)
        rows, cols = np.triu_indices(6)
        cov = np.full((size, 6, 6), np.nan)
        cov[:, rows, cols] = upper
        cov[:, cols, rows] = upper
        estimate = EstimateLog(value=value, covariance=cov, rejected=integers(ints["EKF_REJ"]))
    att_a = floats(att, 2)
    pos_a = floats(pos, 4)
    pos_r = floats(pos_ref, 4)
    att_r = floats(att_ref, 2)
    actual = Channels(x=pos_a[:, 0], h=-pos_a[:, 1], vx=pos_a[:, 2], vz=pos_a[:, 3],
                      theta=att_a[:, 0], q=att_a[:, 1])
    reference = Channels(x=pos_r[:, 0], h=-pos_r[:, 1], vx=pos_r[:, 2], vz=pos_r[:, 3],
                         theta=att_r[:, 0], q=att_r[:, 1])
    return FlightLog(
        step=steps,
        t_s=steps * CONTROL_PERIOD_S,
        u_cmd=np.vstack([u_cmd[int(k)] for k in steps]),
        tau_c=floats(tau["TAU_C"], 3),
        tau_a=floats(tau["TAU_A"], 3),
        ca_iter=integers(ints["CA_ITER"]),
        ca_iterl=integers(ints["CA_ITERL"]),
        ca_wset=integers(ints["CA_WSET"]),
        ca_wrate=integers(ints["CA_WRATE"]),
        ca_wsetc=integers(ints["CA_WSETC"]),
        ca_conv=integers(ints["CA_CONV"]),
        faults=integers(ints["FAULTS"]),
        actual=actual,
        reference=reference,
        statustexts=tuple(texts),
        lost_packets=seq.lost,
        out_of_order_packets=seq.out_of_order,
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


def _step_us(time_usec: int) -> int:
    return int(round(time_usec / (CONTROL_PERIOD_S * 1e6)))


def _step_ms(time_boot_ms: int) -> int:
    return int(round(time_boot_ms / (CONTROL_PERIOD_S * 1e3)))


def _text(value: object) -> str:
    if isinstance(value, bytes):
        return value.decode("ascii", errors="replace").rstrip("\x00")
    return str(value).rstrip("\x00")


# ---------------------------------------------------------------------------------------------- metrics
def float32_tolerance(u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Per-actuator tolerance for counting violations in float32-carried commands (module docstring)."""
    u_min = np.asarray(u_min, dtype=float)
    u_max = np.asarray(u_max, dtype=float)
    magnitude = np.maximum(np.abs(u_min), np.abs(u_max)).astype(np.float32)
    ulp = np.spacing(magnitude).astype(float)
    return 2.0 * np.maximum(ulp, EPS32 * (u_max - u_min) / 2.0) + AT_BOUND_TOL


@dataclass(frozen=True)
class Violations:
    """Constraint violations of one actuator-value sequence."""

    position: int                 # samples x actuators beyond a position limit (+ tolerance)
    rate: int                     # consecutive-sample pairs x actuators beyond rate dt (+ tolerance)
    max_position_excess: float    # largest excess beyond a position limit (SI; 0 if none)
    max_rate_excess: float        # largest excess beyond the rate allowance (SI; 0 if none)
    per_actuator_position: tuple[int, ...]
    per_actuator_rate: tuple[int, ...]

    @property
    def total(self) -> int:
        """position + rate."""
        return self.position + self.rate


def count_violations(
    values: np.ndarray,
    step: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    rate_limit: np.ndarray,
    tolerance: np.ndarray,
    *,
    dt_s: float = CONTROL_PERIOD_S,
    exclude: np.ndarray | None = None,
) -> Violations:
    """Count position and rate violations of a (K, m) sequence sampled at integer control steps ``step``.

    The rate allowance between two samples g steps apart is rate_limit dt g. ``exclude`` (K, m) bool masks
    samples that are not held to the limits (failed actuators); a pair is skipped when either end is excluded.
    NaN samples are skipped.
    """
    values = np.asarray(values, dtype=float)
    step = np.asarray(step)
    if values.ndim != 2 or values.shape[0] != step.shape[0]:
        raise ValueError(f"values must be (K, m) with K = len(step) (got {values.shape}, {step.shape})")
    m = values.shape[1]
    for label, array in (("u_min", u_min), ("u_max", u_max), ("rate_limit", rate_limit), ("tolerance", tolerance)):
        if np.shape(array) != (m,):
            raise ValueError(f"{label} must have shape ({m},) (got {np.shape(array)})")
    mask = np.isfinite(values)
    if exclude is not None:
        mask &= ~np.asarray(exclude, dtype=bool)
    below = np.where(mask, (u_min - tolerance) - values, -np.inf)
    above = np.where(mask, values - (u_max + tolerance), -np.inf)
    pos_excess = np.maximum(below, above)
    pos_viol = pos_excess > 0.0
    if values.shape[0] >= 2:
        gap = np.diff(step).astype(float)[:, None]
        allowance = rate_limit[None, :] * dt_s * gap + tolerance[None, :]
        pair_ok = mask[1:] & mask[:-1] & (gap > 0)
        rate_excess = np.where(pair_ok, np.abs(np.diff(values, axis=0)) - allowance, -np.inf)
    else:
        rate_excess = np.full((0, m), -np.inf)
    rate_viol = rate_excess > 0.0
    # The excess is reported beyond the limit itself (the tolerance added back).
    return Violations(
        position=int(pos_viol.sum()),
        rate=int(rate_viol.sum()),
        max_position_excess=float(np.max(pos_excess[pos_viol] + np.broadcast_to(tolerance, pos_excess.shape)[pos_viol]))
        if pos_viol.any() else 0.0,
        max_rate_excess=float(np.max(rate_excess[rate_viol] + np.broadcast_to(tolerance, rate_excess.shape)[rate_viol]))
        if rate_viol.any() else 0.0,
        per_actuator_position=tuple(int(v) for v in pos_viol.sum(axis=0)),
        per_actuator_rate=tuple(int(v) for v in rate_viol.sum(axis=0)),
    )


@dataclass(frozen=True)
class TrackingError:
    """RMS and peak of reference - actual over the samples where both exist (SI)."""

    channel: str
    rms: float
    peak: float
    samples: int


def tracking_errors(reference: Channels, actual: Channels) -> tuple[TrackingError, ...]:
    """Tracking error per channel (CHANNELS order); NaN statistics for a channel with no samples."""
    out = []
    for channel in CHANNELS:
        error = np.asarray(reference[channel], dtype=float) - np.asarray(actual[channel], dtype=float)
        error = error[np.isfinite(error)]
        if error.size == 0:
            out.append(TrackingError(channel, math.nan, math.nan, 0))
        else:
            out.append(TrackingError(channel, float(np.sqrt(np.mean(error**2))), float(np.max(np.abs(error))),
                                     int(error.size)))
    return tuple(out)


def moment_range(u_prev: np.ndarray, vehicle: VehicleLimits, dt_s: float = CONTROL_PERIOD_S) -> tuple[float, float]:
    """Range of the pitch moment M = sum x_i T_i sin(Gamma_i) (DESIGN §2) reachable in one step from ``u_prev``.

    Each thruster's box is its position limits intersected with u_prev +- rate dt. M is separable over
    thrusters and, per thruster, linear in T for fixed Gamma, so its extremes lie at T in {T_lo, T_hi} and Gamma
    at a box corner or at +-90 deg when inside the box.
    """
    n = vehicle.n_thrusters
    lo = np.maximum(vehicle.u_min, u_prev - vehicle.rate_limit * dt_s)
    hi = np.minimum(vehicle.u_max, u_prev + vehicle.rate_limit * dt_s)
    m_lo = 0.0
    m_hi = 0.0
    for i in range(n):
        t_candidates = (lo[i], hi[i])
        g_lo, g_hi = lo[n + i], hi[n + i]
        g_candidates = [g_lo, g_hi] + [g for g in (math.pi / 2, -math.pi / 2) if g_lo < g < g_hi]
        values = [vehicle.position_x_m[i] * t * math.sin(g) for t in t_candidates for g in g_candidates]
        m_lo += min(values)
        m_hi += max(values)
    return m_lo, m_hi


@dataclass(frozen=True)
class MomentPriority:
    """|M_c - M_achieved| while the allocator is saturated (a working-set bound active)."""

    saturated_samples: int
    attainable_samples: int                 # saturated and the moment demand alone was attainable
    max_error_attainable_nm: float          # over the attainable ones (NaN if none)
    max_error_saturated_nm: float           # over every saturated sample (NaN if none)
    rms_error_attainable_nm: float
    max_fz_error_saturated_n: float
    max_fx_error_saturated_n: float


def moment_priority(flight: FlightLog, vehicle: VehicleLimits) -> MomentPriority:
    """The pitch-moment priority check of the task (DESIGN §4: Wv = diag(1, 2, 10), moment first).

    A sample counts when it is saturated (CA_WSET != 0), both TAU_C and TAU_A are present, the previous step's
    command is present (its rate box) and no actuator is declared failed (FAULTS bits 16+). It is "attainable"
    when M_c lies inside the one-step moment range from the previous command (:func:`moment_range`) by
    ATTAINABLE_MARGIN_NM.
    """
    saturated = (flight.ca_wset > 0) & np.all(np.isfinite(flight.tau_c), axis=1) & np.all(
        np.isfinite(flight.tau_a), axis=1)
    failed = (flight.faults >= 0) & ((flight.faults >> ACTUATOR_FAILED_BIT0) != 0)
    consecutive = np.zeros_like(saturated)
    consecutive[1:] = np.diff(flight.step) == 1
    usable = saturated & consecutive & ~failed
    err = np.abs(flight.tau_c - flight.tau_a)
    attainable = np.zeros_like(usable)
    for j in np.flatnonzero(usable):
        m_lo, m_hi = moment_range(flight.u_cmd[j - 1], vehicle)
        m_c = flight.tau_c[j, 2]
        attainable[j] = (m_lo + ATTAINABLE_MARGIN_NM) <= m_c <= (m_hi - ATTAINABLE_MARGIN_NM)

    def peak(values: np.ndarray) -> float:
        return float(np.max(values)) if values.size else math.nan

    att_err = err[attainable, 2]
    return MomentPriority(
        saturated_samples=int(usable.sum()),
        attainable_samples=int(attainable.sum()),
        max_error_attainable_nm=peak(att_err),
        max_error_saturated_nm=peak(err[usable, 2]),
        rms_error_attainable_nm=float(np.sqrt(np.mean(att_err**2))) if att_err.size else math.nan,
        max_fz_error_saturated_n=peak(err[usable, 1]),
        max_fx_error_saturated_n=peak(err[usable, 0]),
    )


@dataclass(frozen=True)
class LevelIterations:
    """How strict priority spent the iteration budget: per level (in strict_order), over the samples with CA_ITERL."""

    samples: int
    max_iterations: tuple[int, ...]
    mean_iterations: tuple[float, ...]
    share: tuple[float, ...]  # each level's part of all iterations spent


def level_iterations(word: np.ndarray, levels: int = 3) -> LevelIterations | None:
    """Unpack CA_ITERL (8 bits per level, the first level lowest); None when the run sent none (weighted)."""
    word = np.asarray(word, dtype=np.int64)
    valid = word >= 0
    if not valid.any():
        return None
    counts = np.stack([(word[valid] >> (8 * level)) & 0xFF for level in range(levels)], axis=1)
    total = float(counts.sum())
    return LevelIterations(
        samples=int(valid.sum()),
        max_iterations=tuple(int(c) for c in counts.max(axis=0)),
        mean_iterations=tuple(float(c) for c in counts.mean(axis=0)),
        share=tuple(float(c) / total if total else 0.0 for c in counts.sum(axis=0)),
    )


@dataclass(frozen=True)
class FinalCheck:
    """One final target checked at the last sample."""

    channel: str
    target: float
    actual: float
    tolerance: float

    @property
    def ok(self) -> bool:
        """|actual - target| <= tolerance."""
        return bool(abs(self.actual - self.target) <= self.tolerance)


def final_checks(targets: Sequence[FinalTarget], channels: Channels) -> tuple[FinalCheck, ...]:
    """Check each target against the channel's last finite value."""
    out = []
    for target in targets:
        values = np.asarray(channels[target.channel], dtype=float)
        finite = values[np.isfinite(values)]
        actual = float(finite[-1]) if finite.size else math.nan
        out.append(FinalCheck(target.channel, target.value, actual, target.tolerance))
    return tuple(out)


@dataclass(frozen=True)
class EstimationSummary:
    """Estimate - truth per state (SI), the NEES check and the innovations rejected."""

    samples: int
    rms: dict[str, float]
    peak: dict[str, float]
    nees_inside_fraction: float
    nees_median: float
    innovations_rejected: int

    def to_json(self) -> dict:
        """JSON-ready (units in the key names)."""
        return {"samples": self.samples,
                "rms_si": {k: _finite_or_none(v) for k, v in self.rms.items()},
                "peak_si": {k: _finite_or_none(v) for k, v in self.peak.items()},
                "units": dict(ESTIMATION_UNITS),
                "nees_bounds": list(NEES_BOUNDS),
                "nees_inside_fraction": _finite_or_none(self.nees_inside_fraction),
                "nees_median": _finite_or_none(self.nees_median),
                "innovations_rejected": self.innovations_rejected}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def estimation_errors(flight: FlightLog, truth: TruthLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Estimate - truth (K, 6) over :data:`ESTIMATION_STATES`, the NEES (K,) and which steps have both."""
    assert flight.estimate is not None
    state, found = truth_on_steps(truth, flight.step)
    u, w, q, theta, x, z = (state[:, i] for i in range(6))
    truth6 = np.column_stack([x, -z, u, w, theta, q])
    error = flight.estimate.value - truth6
    error[:, 4] = (error[:, 4] + math.pi) % (2.0 * math.pi) - math.pi
    ok = found & np.all(np.isfinite(error), axis=1) & np.all(np.isfinite(flight.estimate.covariance), axis=(1, 2))
    nees = np.full(flight.step.size, np.nan)
    for j in np.flatnonzero(ok):
        try:
            nees[j] = float(error[j] @ np.linalg.solve(flight.estimate.covariance[j], error[j]))
        except np.linalg.LinAlgError:
            ok[j] = False
    return error, nees, ok


def estimation_summary(flight: FlightLog, truth: TruthLog) -> EstimationSummary | None:
    """:class:`EstimationSummary` of a run flown on the estimator (None when the tlog has no estimate)."""
    if flight.estimate is None:
        return None
    error, nees, ok = estimation_errors(flight, truth)
    if not ok.any():
        return None
    e = error[ok]
    rms = {name: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, name in enumerate(ESTIMATION_STATES)}
    peak = {name: float(np.max(np.abs(e[:, i]))) for i, name in enumerate(ESTIMATION_STATES)}
    n = nees[ok]
    inside = float(np.mean((n >= NEES_BOUNDS[0]) & (n <= NEES_BOUNDS[1])))
    rejected = flight.estimate.rejected[flight.estimate.rejected >= 0]
    return EstimationSummary(samples=int(ok.sum()), rms=rms, peak=peak, nees_inside_fraction=inside,
                             nees_median=float(np.median(n)), innovations_rejected=int(rejected.max()) if rejected.size else 0)


# ---------------------------------------------------------------------------------------------- summary
@dataclass(frozen=True)
class RunSummary:
    """Everything Table 5 (and a bit more) says about one run."""

    acm: str
    method: str
    vehicle: str
    duration_s: float
    samples: int
    tracking: tuple[TrackingError, ...]
    constraints: tuple[ConstraintActivation, ...]
    cartesian_constraints: tuple[ConstraintActivation, ...]  # CA1's solver bounds (CA_WSETC), else empty
    max_ca_iterations: int
    ca_iteration_limit_samples: int
    level_iterations: "LevelIterations | None"
    violations_tlog_commands: Violations
    violations_truth_commands: Violations | None
    violations_truth_positions: Violations | None
    moment: MomentPriority
    final: tuple[FinalCheck, ...]
    final_source: str
    lost_packets: int
    missing_steps: int
    duplicate_steps: int
    statustexts: tuple[str, ...]
    tolerance: tuple[float, ...]
    tracking_source: str = "tlog"                 # "truth" when a truth log existed
    estimation: EstimationSummary | None = None   # the FCS flew on its estimator and a truth log exists

    @property
    def violations_total(self) -> int:
        """All violations counted (tlog commands + truth commands + truth positions)."""
        total = self.violations_tlog_commands.total
        for v in (self.violations_truth_commands, self.violations_truth_positions):
            if v is not None:
                total += v.total
        return total

    @property
    def final_ok(self) -> bool:
        """Every final target met."""
        return all(check.ok for check in self.final)

    @property
    def setpoints_rejected(self) -> int:
        """Setpoints the FCS rejected when they fell due (its STATUSTEXTs raising SETPOINT_REJECTED)."""
        return sum(1 for text in self.statustexts if text.startswith("FAULT SET SETPOINT_REJECTED"))

    def to_json(self) -> dict:
        """A JSON-ready view (plain types; angles in SI like every other value, units in the key names)."""
        def viol(v: Violations | None) -> dict | None:
            if v is None:
                return None
            return {"position": v.position, "rate": v.rate, "total": v.total,
                    "max_position_excess": v.max_position_excess, "max_rate_excess": v.max_rate_excess,
                    "per_actuator_position": list(v.per_actuator_position),
                    "per_actuator_rate": list(v.per_actuator_rate)}

        def num(value: float) -> float | None:
            return None if not math.isfinite(value) else value

        return {
            "acm": self.acm,
            "method": self.method,
            "vehicle": self.vehicle,
            "duration_s": self.duration_s,
            "samples": self.samples,
            "tracking_error_si": {t.channel: {"rms": num(t.rms), "peak": num(t.peak), "samples": t.samples}
                                  for t in self.tracking},
            "tracking_source": self.tracking_source,
            "estimation": None if self.estimation is None else self.estimation.to_json(),
            "constraints_activated": [_activation_json(c) for c in self.constraints],
            "cartesian_constraints_activated": [_activation_json(c) for c in self.cartesian_constraints],
            "max_ca_iterations": self.max_ca_iterations,
            "ca_iteration_limit_samples": self.ca_iteration_limit_samples,
            "strict_levels": None if self.level_iterations is None else {
                "samples": self.level_iterations.samples,
                "max_iterations": list(self.level_iterations.max_iterations),
                "mean_iterations": list(self.level_iterations.mean_iterations),
                "share_of_iterations": list(self.level_iterations.share),
            },
            "violations": {
                "tlog_commands": viol(self.violations_tlog_commands),
                "truth_commands": viol(self.violations_truth_commands),
                "truth_positions": viol(self.violations_truth_positions),
                "total": self.violations_total,
                "tolerance_si": list(self.tolerance),
            },
            "moment_priority": {
                "saturated_samples": self.moment.saturated_samples,
                "attainable_samples": self.moment.attainable_samples,
                "max_error_attainable_nm": num(self.moment.max_error_attainable_nm),
                "rms_error_attainable_nm": num(self.moment.rms_error_attainable_nm),
                "max_error_saturated_nm": num(self.moment.max_error_saturated_nm),
                "max_fz_error_saturated_n": num(self.moment.max_fz_error_saturated_n),
                "max_fx_error_saturated_n": num(self.moment.max_fx_error_saturated_n),
            },
            "final": {
                "source": self.final_source,
                "ok": self.final_ok,
                "checks": [{"channel": c.channel, "target": c.target, "actual": num(c.actual),
                            "tolerance": c.tolerance, "ok": c.ok} for c in self.final],
            },
            "setpoints_rejected": self.setpoints_rejected,
            "lost_packets": self.lost_packets,
            "missing_steps": self.missing_steps,
            "duplicate_steps": self.duplicate_steps,
            "statustexts": list(self.statustexts),
        }


def _activation_json(c: ConstraintActivation) -> dict:
    return {"actuator": c.actuator, "name": c.name, "side": c.side, "kind": c.kind, "label": c.label,
            "symbol": c.symbol, "symbol_text": c.symbol_text, "samples": c.samples, "first_t_s": c.first_t_s,
            "last_t_s": c.last_t_s, "intervals_s": [list(pair) for pair in c.intervals]}


def summarise(
    *,
    acm: Acm,
    method: str,
    vehicle: VehicleLimits,
    flight: FlightLog,
    truth: TruthLog | None,
    lost_packets: int | None = None,
) -> RunSummary:
    """Compute the run summary. ``lost_packets`` overrides the tlog's own sequence-gap count (e.g. the link's,
    which also saw packets it could not record)."""
    m = 2 * vehicle.n_thrusters
    if flight.n_actuators != m:
        raise AnalysisError(f"telemetry has {flight.n_actuators} actuators, vehicle {vehicle.name} has {m}")
    tol = float32_tolerance(vehicle.u_min, vehicle.u_max)
    # Commands are held to the limits always, also for failed actuators (the allocator's guarantee).
    v_tlog = count_violations(flight.u_cmd, flight.step, vehicle.u_min, vehicle.u_max, vehicle.rate_limit, tol)
    v_truth_cmd = v_truth_pos = None
    final_source = "tlog"
    channels = flight.actual
    tracked = flight.actual
    estimation = None
    if truth is not None:
        if truth.actuator_command.shape[1] != m:
            raise AnalysisError(f"truth log has {truth.actuator_command.shape[1]} actuators, vehicle has {m}")
        truth_step = np.round(truth.time_s / CONTROL_PERIOD_S).astype(np.int64)
        v_truth_cmd = count_violations(truth.actuator_command, truth_step, vehicle.u_min, vehicle.u_max,
                                       vehicle.rate_limit, tol)
        failed = truth.failure_code != 0
        v_truth_pos = count_violations(truth.actuator_position, truth_step, vehicle.u_min, vehicle.u_max,
                                       vehicle.rate_limit, tol, exclude=failed)
        channels = truth_channels(truth)
        final_source = "truth"
        state, _ = truth_on_steps(truth, flight.step)
        tracked = _channels_of_states(state)
        estimation = estimation_summary(flight, truth)
    valid_iter = flight.ca_iter[flight.ca_iter >= 0]
    actuator_bounds, cartesian_bounds = constraints_activated(
        flight.t_s, flight.ca_wset, flight.ca_wrate, vehicle.thruster_names, vehicle.position_x_m, flight.ca_wsetc)
    # CA_ITER_LIMIT is fault bit 1 (docs/architecture.md §6).
    at_limit = int(np.sum((flight.faults >= 0) & ((flight.faults & 0b10) != 0)))
    return RunSummary(
        acm=acm.name,
        method=method,
        vehicle=vehicle.name,
        duration_s=acm.duration_s,
        samples=int(flight.step.size),
        tracking=tracking_errors(flight.reference, tracked),
        constraints=actuator_bounds,
        cartesian_constraints=cartesian_bounds,
        max_ca_iterations=int(valid_iter.max()) if valid_iter.size else -1,
        ca_iteration_limit_samples=at_limit,
        level_iterations=level_iterations(flight.ca_iterl),
        violations_tlog_commands=v_tlog,
        violations_truth_commands=v_truth_cmd,
        violations_truth_positions=v_truth_pos,
        moment=moment_priority(flight, vehicle),
        final=final_checks(acm.final, channels),
        final_source=final_source,
        lost_packets=flight.lost_packets if lost_packets is None else lost_packets,
        missing_steps=flight.missing_steps,
        duplicate_steps=flight.duplicate_steps,
        statustexts=flight.statustexts,
        tolerance=tuple(float(t) for t in tol),
        tracking_source=final_source,
        estimation=estimation,
    )


def write_summary_json(path: str | Path, payload: dict) -> None:
    """Write a summary (``RunSummary.to_json()`` or a compare payload) as indented JSON."""
    Path(path).write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")


# ---------------------------------------------------------------------------------------------- table
PAPER_MAX_CA_ITERATIONS = {"ca1": 5, "ca2": 7, "ca3": 11}
"""Table 5's "CA Iterations" (the same for ACM 1 and ACM 2), printed beside ours."""


def _symbols(s: RunSummary) -> str:
    actuator = " ".join(c.symbol_text for c in s.constraints)
    if s.cartesian_constraints:
        return " ".join(c.symbol_text for c in s.cartesian_constraints) + " | " + (actuator or "none")
    return actuator or "none"


def format_table(summaries: Sequence[RunSummary]) -> str:
    """The summaries as a text table in the form of the paper's Table 5 (plus the numbers behind it), then the
    activated constraints in the paper's notation with the intervals they were active
    (:mod:`ground.constraints`)."""
    header = (
        f"{'CA':<5} {'ACM':<10} "
        + " ".join(f"{c + ' [' + CHANNEL_UNITS[c] + ']':>17}" for c in CHANNELS)
        + f" {'iter (paper)':>12} {'viol cmd/truth':>14} {'lost':>5} {'final':>5}  constraints activated"
    )
    sub = (f"{'':<5} {'':<10} " + " ".join(f"{'rms / peak':>17}" for _ in CHANNELS))
    lines = ["Table 5 - CA approaches performance summary (tracking error = reference - actual)", header, sub,
             "-" * len(header)]
    for s in summaries:
        cells = []
        for t in s.tracking:
            scale = CHANNEL_SCALE[t.channel]
            if t.samples == 0:
                cells.append(f"{'-':>17}")
            else:
                cells.append(f"{t.rms * scale:>8.3g} / {t.peak * scale:<6.3g}")
        truth_total = "-"
        if s.violations_truth_commands is not None and s.violations_truth_positions is not None:
            truth_total = str(s.violations_truth_commands.total + s.violations_truth_positions.total)
        viol = f"{s.violations_tlog_commands.total}/{truth_total}"
        paper = PAPER_MAX_CA_ITERATIONS.get(s.method)
        iterations = f"{s.max_ca_iterations} ({paper if paper is not None else '-'})"
        lines.append(
            f"{s.method:<5} {s.acm:<10} " + " ".join(cells)
            + f" {iterations:>12} {viol:>14} {s.lost_packets:>5} {'ok' if s.final_ok else 'MISS':>5}  {_symbols(s)}"
        )
    strict = [s for s in summaries if s.level_iterations is not None]
    if strict:
        lines.append("")
        lines.append("Strict priority, the iteration budget per level (levels in strict_order; max / mean per step, share):")
        for s in strict:
            li = s.level_iterations
            parts = ", ".join(f"level {k + 1} {mx} / {mean:.2f} ({share:.0%})" for k, (mx, mean, share)
                              in enumerate(zip(li.max_iterations, li.mean_iterations, li.share)))
            lines.append(f"  {s.method:<5} {s.acm:<10} {parts}; steps at i_max: {s.ca_iteration_limit_samples}")
    lines.append("")
    lines.append("Constraints activated, in the paper's notation (bar upper, underline lower, dot rate; f fore, r rear;"
                 " CA1 first its cartesian box T_x / T_z), with the intervals they were held:")
    for s in summaries:
        bounds = list(s.cartesian_constraints) + list(s.constraints)
        if not bounds:
            lines.append(f"  {s.method:<5} {s.acm:<10} none")
        for c in bounds:
            lines.append(f"  {s.method:<5} {s.acm:<10} {c.symbol_text:<8} {c.label:<22} {c.samples:>6} samples  "
                         f"{c.intervals_text()}")
    return "\n".join(lines)
