"""The plant's MAVLink endpoint on the simulation link, and its lockstep and real-time loops.

Wire protocol: ``shared/DESIGN.md`` §5 and ``docs/architecture.md`` §5. Per step k (time_usec = k * 10000)
the plant sends ``ACTUATOR_OUTPUT_STATUS`` (actual actuator positions, SI, ordered as u) and then
``ODOMETRY`` (the state of step k is complete), and takes ``HIL_ACTUATOR_CONTROLS`` back. With sensors
(``sitl.sensors``) it sends ``ACTUATOR_OUTPUT_STATUS``, ``HIL_GPS`` when a fix is due, and ``HIL_SENSOR`` last
instead of ODOMETRY (:func:`step_values` gives a step's messages as field values, encoded straight into frames;
:func:`step_messages` the same as pymavlink objects), all of a step in one datagram. Framing, signing and decoding
are :mod:`sitl.wire`'s, on a plain non-blocking socket (:class:`UdpTransport`); each datagram is parsed on its own,
only the FCS's address and ids are heard (docs/decisions/wire.md WIR-11), and every accepted frame goes through
:meth:`PlantEndpoint.dispatch_frame` (a pymavlink object through :meth:`PlantEndpoint.dispatch`): the handlers
behind those two are the one place where inbound traffic is judged. A lockstep state is re-sent after
:class:`ResendTimer`'s timeout; :class:`LossyTransport` is ``--sim-loss``.

The physics is not in this module: the loops drive any object with the :class:`PlantLike` interface.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import random
import select
import socket
import threading
import time
import collections
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sitl import failures
from sitl.clock import Clock, LockstepPacer, RealTimeTicker
from sitl.failures import FailureKind, FailureUnit
from sitl.mav import mavlink2
from sitl.sensors import GPS_ORIGIN_LON_DEG, SensorFrame, SensorSuite
from sitl.wire import Codec, Frame

LOGGER = logging.getLogger(__name__)

PLANT_SYSID = 1
PLANT_COMPID = mavlink2.MAV_COMP_ID_USER1  # 25
FCS_SYSID = 1
FCS_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
MAX_DATAGRAM = 65535
SIM_LINK_MESSAGES = (  # the codec's hot set on the simulation link, both directions
    mavlink2.MAVLink_actuator_output_status_message, mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_actuator_controls_message, mavlink2.MAVLink_command_long_message,
    mavlink2.MAVLink_command_ack_message)
SIM_PORT_BASE = 14560
PORTS_PER_INSTANCE = 10
MAX_INSTANCE = (65535 - SIM_PORT_BASE) // PORTS_PER_INSTANCE
STEP_USEC = 10_000
STEP_S = STEP_USEC * 1e-6
DEFAULT_RESEND_TIMEOUT_S = 0.2   # the longest wait before a re-send (backing off from a slow or absent FCS)
DEFAULT_RESEND_MIN_S = 0.001     # the shortest: a loopback round trip is well below it
INITIAL_RESEND_S = 0.02          # before the first round trip has been measured
MAX_ACTUATORS = 16  # HIL_ACTUATOR_CONTROLS.controls has 16 channels
ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # 128
# The contract names MAV_ESTIMATOR_TYPE_SIM, which the common dialect does not define (docs/decisions/wire.md WIR-2).
ODOMETRY_ESTIMATOR_TYPE = mavlink2.MAV_ESTIMATOR_TYPE_UNKNOWN
CONTROL_CLIP_TOLERANCE = 1e-6
WAIT_SLICE_S = 0.05  # longest single wait on the socket, so a stop request is seen promptly

FAILURE_UNIT_NAMES: dict[FailureUnit, str] = {FailureUnit.THRUST: "thrust", FailureUnit.TILT: "tilt"}
GPS_UNIT = mavlink2.FAILURE_UNIT_SENSOR_GPS  # 4
GPS_KINDS = (FailureKind.OK, FailureKind.OFF, FailureKind.WRONG)
GPS_OFFSET_MAX_M = 1e5
HIL_SENSOR_FIELDS = (mavlink2.HIL_SENSOR_UPDATED_XACC | mavlink2.HIL_SENSOR_UPDATED_ZACC
                     | mavlink2.HIL_SENSOR_UPDATED_YGYRO | mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
                     | mavlink2.HIL_SENSOR_UPDATED_PRESSURE_ALT)


def sim_url_for_instance(instance: int) -> str:
    """Return the plant's default connection URL for instance ``instance`` (FCS port 14560 + 10 N).

    Raises
    ------
    ValueError
        If ``instance`` is not an integer in 0..MAX_INSTANCE.
    """
    if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(f"instance must be an integer in 0..{MAX_INSTANCE}, got {instance!r}")
    return f"udpout:127.0.0.1:{SIM_PORT_BASE + PORTS_PER_INSTANCE * instance}"


class PlantLike(Protocol):
    """What the loops need from the physics (``sitl.plant.Plant``, docs/architecture.md §4)."""

    @property
    def state(self) -> np.ndarray: ...

    @property
    def actuator_position(self) -> np.ndarray: ...

    @property
    def actuator_physical(self) -> np.ndarray: ...

    @property
    def actuator_command(self) -> np.ndarray: ...

    @property
    def failure_code(self) -> np.ndarray: ...

    def state_derivative(self) -> np.ndarray: ...

    def step(self, u_cmd: np.ndarray, dt_s: float = 0.01) -> None: ...

    def inject(self, unit: str, kind: Any, instance: int, factor: float = 0.0) -> Any: ...


class StepRecorder(Protocol):
    """Receives one row per integrated step (``sitl.truthlog.TruthLog`` has this interface)."""

    def append(
        self,
        time_s: float,
        state: np.ndarray,
        actuator_position: np.ndarray,
        actuator_command: np.ndarray,
        failure_code: np.ndarray,
        actuator_physical: np.ndarray | None = None,
    ) -> None:
        """Record the state sent for a step, the command it was integrated with and the failures during it."""
        ...


@dataclass
class LinkCounters:
    """What happened on the link; reported at exit."""

    steps: int = 0
    states_sent: int = 0
    resends: int = 0
    answers: int = 0
    stale_answers: int = 0
    rejected_nonfinite: int = 0
    clipped_controls: int = 0
    disarmed_answers: int = 0
    bad_packets: int = 0
    unexpected: int = 0
    failures_accepted: int = 0
    failures_rejected: int = 0
    failures_applied: int = 0
    commands_unsupported: int = 0
    overruns: int = 0
    foreign: int = 0          # frames from another address than the FCS's, or from other ids
    malformed: int = 0        # truncated or corrupt frames, bytes that are no frame (bad_packets = + unknown)
    unknown: int = 0          # message ids the dialect does not know
    unsigned: int = 0         # with a key: frames without a signature
    bad_signature: int = 0    # with a key: frames whose signature does not match
    replayed: int = 0         # with a key: frames whose signing timestamp is not newer than their stream's
    loss_dropped_out: int = 0  # --sim-loss: datagrams not sent
    loss_dropped_in: int = 0   # --sim-loss: datagrams not taken
    run_wall_us: int = 0       # lockstep: wall time from the first answer to the last step (steps/s = steps / it)

    @property
    def rejected_signing(self) -> int:
        """Frames refused by the signing rules."""
        return self.unsigned + self.bad_signature + self.replayed

    @property
    def dropped(self) -> int:
        """Every received packet that was not used: malformed, unexpected, stale, non-finite, foreign or
        refused by the signing rules."""
        return (self.bad_packets + self.unexpected + self.stale_answers + self.rejected_nonfinite + self.foreign
                + self.rejected_signing)

    def summary(self) -> str:
        """One line with every counter."""
        return (
            f"steps={self.steps} states_sent={self.states_sent} resends={self.resends} answers={self.answers} "
            f"dropped={self.dropped} (bad={self.bad_packets} unexpected={self.unexpected} "
            f"stale={self.stale_answers} nonfinite={self.rejected_nonfinite} foreign={self.foreign} "
            f"unsigned={self.unsigned} bad_signature={self.bad_signature} replayed={self.replayed}) "
            f"clipped={self.clipped_controls} "
            f"disarmed={self.disarmed_answers} failures accepted={self.failures_accepted} "
            f"rejected={self.failures_rejected} applied={self.failures_applied} "
            f"unsupported_commands={self.commands_unsupported} overruns={self.overruns} "
            f"loss_dropped out={self.loss_dropped_out} in={self.loss_dropped_in}"
        )

    def as_dict(self) -> dict[str, int]:
        """Every counter by name (the ``--stats`` file)."""
        out = {f.name: int(getattr(self, f.name)) for f in dataclasses.fields(self)}
        out["dropped"] = self.dropped
        out["rejected_signing"] = self.rejected_signing
        return out


@dataclass(frozen=True)
class ActuatorAnswer:
    """A validated ``HIL_ACTUATOR_CONTROLS``: echoed time and normalised controls (2n,)."""

    time_usec: int
    controls: np.ndarray
    armed: bool


@dataclass(frozen=True)
class FailureRequest:
    """A validated failure injection (MAV_CMD_INJECT_FAILURE or ``--fail``).

    ``unit`` is ``"thrust"`` or ``"tilt"``; ``kind`` the MAVLink FAILURE_TYPE (0 OK, 1 OFF, 2 STUCK, 4 WRONG,
    5 SLOW); ``effect_time_usec`` the simulation time it takes effect, ``None`` for at once.
    """

    unit: str
    kind: FailureKind
    instance: int
    factor: float
    effect_time_usec: int | None

    def __str__(self) -> str:
        when = "at once" if self.effect_time_usec is None else f"at t = {self.effect_time_usec * 1e-6:g} s"
        who = "every thruster" if self.instance == 0 else f"thruster {self.instance}"
        return f"{self.unit} {self.kind.name} on {who} (factor {self.factor:g}) {when}"


class FailureRequestError(ValueError):
    """A failure request that cannot be accepted; ``result`` is the MAV_RESULT to answer with."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result


def _integral(value: float) -> int | None:
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


def make_failure_request(
    unit_code: float,
    type_code: float,
    instance: float,
    factor: float,
    effect_time_s: float,
    u_min: np.ndarray,
    u_max: np.ndarray,
    gps_available: bool = False,
) -> FailureRequest:
    """Validate MAV_CMD_INJECT_FAILURE parameters (docs/architecture.md §5) into a :class:`FailureRequest`.

    The request is checked exactly as the plant will apply it, by a dry run of
    :func:`sitl.failures.inject` on a scratch healthy table (nothing of the plant is touched).

    Parameters
    ----------
    unit_code, type_code, instance, factor, effect_time_s : float
        param1..param5 of the command (unit 101/102, FAILURE_TYPE, 1-based instance or 0 = all,
        WRONG/SLOW factor, effect time in simulation seconds: NaN for at once).
    u_min, u_max : numpy.ndarray
        (2n,) actuator limits of the plant.
    gps_available : bool
        The plant runs with sensors: FAILURE_UNIT_SENSOR_GPS (4) with OK / OFF / WRONG (param4 = north offset
        in m) is accepted as unit ``"gps"``; otherwise it is unsupported.

    Raises
    ------
    FailureRequestError
        MAV_RESULT_UNSUPPORTED for an unsupported unit or type, MAV_RESULT_DENIED for a bad instance,
        factor or effect time.
    """
    unit_int = _integral(unit_code)
    if unit_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"unsupported failure unit {unit_code!r}")
    type_int = _integral(type_code)
    if type_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"unsupported failure type {type_code!r}")
    instance_int = _integral(instance)
    if instance_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"instance must be an integer, got {instance!r}")
    if math.isnan(effect_time_s):
        effect_usec: int | None = None
    elif not math.isfinite(effect_time_s):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"effect time must be finite or NaN, got {effect_time_s!r}")
    else:
        effect_usec = max(0, round(effect_time_s * 1e6))
    if unit_int == GPS_UNIT:
        return _gps_request(type_int, instance_int, float(factor), effect_usec, gps_available)
    n_actuators = u_min.shape[0]
    try:
        unit = failures.parse_unit(unit_int)
        kind = failures.parse_kind(type_int)
        failures.inject(
            failures.FailureTable.healthy(n_actuators // 2),
            unit,
            kind,
            instance_int,
            float(factor),
            np.array(u_min, dtype=float),
            np.zeros(n_actuators),
            u_min,
            u_max,
        )
    except failures.UnsupportedFailureError as exc:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, str(exc)) from exc
    except failures.FailureError as exc:
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, str(exc)) from exc
    factor_value = float(factor) if kind in (FailureKind.WRONG, FailureKind.SLOW) else 0.0
    return FailureRequest(FAILURE_UNIT_NAMES[unit], kind, instance_int, factor_value, effect_usec)


def _gps_request(type_int: int, instance: int, offset_m: float, effect_usec: int | None,
                 gps_available: bool) -> FailureRequest:
    if not gps_available:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, "GPS failure: the plant runs without sensors")
    if type_int not in [int(kind) for kind in GPS_KINDS]:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"GPS failure type {type_int} unsupported "
                                                                   "(OK 0, OFF 1, WRONG 4)")
    if instance not in (0, 1):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"GPS instance must be 0 or 1, got {instance}")
    kind = FailureKind(type_int)
    if kind == FailureKind.WRONG and not (math.isfinite(offset_m) and abs(offset_m) <= GPS_OFFSET_MAX_M):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED,
                                  f"GPS offset must be finite and within +-{GPS_OFFSET_MAX_M:g} m, got {offset_m!r}")
    return FailureRequest("gps", kind, instance, offset_m if kind == FailureKind.WRONG else 0.0, effect_usec)


def step_values(n_thrusters: int, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                frame: SensorFrame | None) -> list[tuple[type, tuple[Any, ...]]]:
    """The messages of one step, in sending order, as (pymavlink message class, field values in its constructor
    order, extension fields included: what :meth:`sitl.wire.Codec.encode_all` takes).

    Without sensors: ACTUATOR_OUTPUT_STATUS, ODOMETRY (architecture §5). With a sensor frame:
    ACTUATOR_OUTPUT_STATUS, HIL_GPS (when a fix is due; time_usec = the time the fix is valid for), HIL_SENSOR
    last (time_usec = the step's; it completes the step).
    """
    positions = np.asarray(actuator_position, dtype=float).tolist() + [0.0] * (32 - 2 * n_thrusters)
    messages: list[tuple[type, tuple[Any, ...]]] = [
        (mavlink2.MAVLink_actuator_output_status_message, (time_usec, 2 * n_thrusters, positions))]
    if frame is not None:
        if frame.gps is not None:
            messages.append((mavlink2.MAVLink_hil_gps_message, _hil_gps(frame)))
        imu, baro = frame.imu, frame.baro
        messages.append((mavlink2.MAVLink_hil_sensor_message, (
            time_usec, imu.f_x_m_per_s2, 0.0, imu.f_z_m_per_s2, 0.0, imu.q_rad_per_s, 0.0, 0.0, 0.0, 0.0,
            baro.pressure_pa * 0.01, 0.0, baro.altitude_m, 15.0, HIL_SENSOR_FIELDS, 0)))
        return messages
    u, w, q, theta, x, z = np.asarray(state, dtype=float).tolist()
    messages.append((mavlink2.MAVLink_odometry_message, (
        time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, x, 0.0, z,
        [math.cos(0.5 * theta), 0.0, math.sin(0.5 * theta), 0.0], u, 0.0, w, 0.0, q, 0.0, _NAN21, _NAN21, 0,
        ODOMETRY_ESTIMATOR_TYPE, 0)))
    return messages


_NAN21 = (math.nan,) * 21  # ODOMETRY's unknown covariances


def step_messages(mav: Any, n_thrusters: int, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                  frame: SensorFrame | None) -> list[Any]:
    """The messages of :func:`step_values` as pymavlink objects; ``mav`` is anything with pymavlink's ``*_encode``."""
    return [getattr(mav, f"{cls.msgname.lower()}_encode")(*values)
            for cls, values in step_values(n_thrusters, time_usec, state, actuator_position, frame)]


def _hil_gps(frame: SensorFrame) -> tuple[Any, ...]:
    """HIL_GPS field values of a frame's fix: lat/lon about the fixed origin (degE7), alt mm, velocities cm/s."""
    fix = frame.gps
    assert fix is not None
    v_n_cm = round(fix.v_north_m_per_s * 100.0)
    v_d_cm = round(fix.v_down_m_per_s * 100.0)
    cog_cdeg = 0 if v_n_cm >= 0 else 18000
    return (fix.time_usec, 3, round(fix.latitude_deg() * 1e7), round(GPS_ORIGIN_LON_DEG * 1e7),
            round(fix.altitude_m * 1000.0), 100, 100, min(abs(v_n_cm), 65534), v_n_cm, 0, v_d_cm, cog_cdeg, 12, 0, 0)


@dataclass
class FailureQueue:
    """Accepted failure requests waiting for their effect time (simulation microseconds)."""

    pending: list[FailureRequest] = field(default_factory=list)

    def push(self, request: FailureRequest) -> None:
        """Queue ``request`` (kept in arrival order)."""
        self.pending.append(request)

    def pop_due(self, step_time_usec: int) -> list[FailureRequest]:
        """Remove and return, in arrival order, the requests due at a step starting at ``step_time_usec``
        (effect time None or <= the step's start time)."""
        if not self.pending:
            return []
        due: list[FailureRequest] = []
        waiting: list[FailureRequest] = []
        for request in self.pending:
            is_due = request.effect_time_usec is None or request.effect_time_usec <= step_time_usec
            (due if is_due else waiting).append(request)
        self.pending = waiting
        return due


def denormalise_controls(controls: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Map normalised controls c in [-1, 1] to SI: u = u_min + (c + 1) / 2 (u_max - u_min).

    Controls outside [-1, 1] are clipped first, and the result is clipped into [u_min, u_max] (rounding).
    On Python floats (a few actuators: a fraction of the cost of numpy's calls), with numpy's ``np.clip`` rule
    for ties (the bound wins), so the result is the bits of ``np.clip`` on the arrays.
    """
    out = []
    for c, low, high in zip(np.asarray(controls, dtype=float).tolist(), u_min.tolist(), u_max.tolist()):
        c = c if c > -1.0 else -1.0
        c = c if c < 1.0 else 1.0
        u = low + 0.5 * (c + 1.0) * (high - low)
        u = u if u > low else low
        out.append(u if u < high else high)
    return np.array(out)


class Transport(Protocol):
    """One datagram socket of the simulation link (:class:`UdpTransport`; tests plug in their own).

    ``peer`` is where datagrams go and the only address datagrams are taken from (None: a ``udpin``
    transport that has not heard anyone yet).
    """

    peer: tuple[str, int] | None

    def send(self, data: bytes) -> None: ...

    def receive(self) -> tuple[bytes, tuple[str, int]] | None: ...

    def wait(self, timeout_s: float) -> bool: ...

    def close(self) -> None: ...


class UdpTransport:
    """A plain non-blocking UDP socket: ``udpout:HOST:PORT`` sends there (and hears the answers),
    ``udpin:HOST:PORT`` binds there and answers the peer pinned by :class:`PlantEndpoint`.

    Raises
    ------
    OSError
        The socket cannot be opened (e.g. ``udpin`` on a port in use), naming the URL.
    ValueError
        A URL that is not ``udpout:``, ``udpin:`` or ``udp:`` HOST:PORT.
    """

    def __init__(self, url: str, spin_s: float = 0.0) -> None:
        self._spin_s = spin_s  # lockstep: busy-poll this long in wait() before blocking (docs/decisions/wire.md WIR-15)
        parts = url.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp") or not parts[2].isdigit():
            raise ValueError(f"connection URL must be udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
        address = (parts[1], int(parts[2]))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if parts[0] == "udpout":
                self._sock.bind(("127.0.0.1" if parts[1] in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
                self.peer: tuple[str, int] | None = (socket.gethostbyname(parts[1]), address[1])
            else:
                self._sock.bind(address)
                self.peer = None
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot open {url}: {exc.strerror or exc}") from exc
        self.send_errors = 0

    def fileno(self) -> int:
        """The socket's descriptor."""
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        """One datagram to the peer (dropped when there is none yet; a refused send is counted, never fatal)."""
        if self.peer is None:
            return
        try:
            self._sock.sendto(data, self.peer)
        except OSError:
            self.send_errors += 1

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next datagram and its source address, None when nothing is waiting."""
        while True:
            try:
                return self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return None
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # ICMP from an earlier send: not a datagram
                return None

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a datagram; whether one is waiting. With a busy-poll window, poll
        without blocking for up to that long first (a blocked process costs its peer a wake-up per datagram)."""
        timeout_s = max(timeout_s, 0.0)
        if self._spin_s > 0.0:
            start_s = time.perf_counter()
            end_s = start_s + min(self._spin_s, timeout_s)
            while True:
                if select.select([self._sock], [], [], 0.0)[0]:
                    return True
                now_s = time.perf_counter()
                if now_s >= end_s:
                    break
                os.sched_yield()  # a runnable process on this core (the FCS, another run) goes first
            timeout_s = max(0.0, timeout_s - (now_s - start_s))
        readable, _, _ = select.select([self._sock], [], [], timeout_s)
        return bool(readable)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class LossyTransport:
    """``--sim-loss P --loss-seed N``: drops a seeded fraction P of the datagrams in both directions.

    The draws come from one ``random.Random(seed)`` in the order datagrams are sent and received, so a run's
    losses are reproducible as far as the order of events is.
    """

    def __init__(self, inner: Transport, loss: float, seed: int) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss fraction must be in [0, 1), got {loss!r}")
        self._inner = inner
        self._loss = loss
        self._rng = random.Random(seed)
        self.dropped_out = 0
        self.dropped_in = 0

    @property
    def peer(self) -> tuple[str, int] | None:
        """The inner transport's peer."""
        return self._inner.peer

    @peer.setter
    def peer(self, value: tuple[str, int] | None) -> None:
        self._inner.peer = value

    def send(self, data: bytes) -> None:
        """Send, unless this datagram is drawn lost."""
        if self._rng.random() < self._loss:
            self.dropped_out += 1
            return
        self._inner.send(data)

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next datagram not drawn lost."""
        while True:
            got = self._inner.receive()
            if got is None or self._rng.random() >= self._loss:
                return got
            self.dropped_in += 1

    def wait(self, timeout_s: float) -> bool:
        """The inner transport's wait."""
        return self._inner.wait(timeout_s)

    def close(self) -> None:
        """Close the inner transport."""
        self._inner.close()


class PlantEndpoint:
    """The plant's end of the simulation link (sysid 1, compid MAV_COMP_ID_USER1).

    Only the FCS is heard: datagrams from any address but the transport's peer, and frames from any ids but the
    FCS's (1/1), are dropped and counted; with a key every unsigned, badly signed or replayed frame too
    (:mod:`sitl.wire`). MAV_CMD_INJECT_FAILURE is taken only from the FCS unless ``allow_inject`` (tests).

    Parameters
    ----------
    url : str
        ``udpout:127.0.0.1:<14560 + 10 N>`` (the FCS listens with udpin), or ``udpin:HOST:PORT``.
    u_min, u_max : numpy.ndarray
        (2n,) the plant's actuator limits, ordered as u = [T_1..T_n, Gamma_1..Gamma_n] (failure requests are
        validated against them).
    queue : FailureQueue
        Where accepted MAV_CMD_INJECT_FAILURE requests go.
    counters : LinkCounters
        Updated by everything the endpoint does.
    transport : Transport, optional
        An already open transport (tests, benchmarks); ``url`` is then only a label.
    key : bytes, optional
        32-byte signing key: sign everything, accept only frames signed with it.
    allow_inject : bool
        Accept MAV_CMD_INJECT_FAILURE from any sender that reaches the socket (today's behaviour, for tests).
    gps_available : bool
        The plant sends sensors: GPS failures are accepted (:func:`make_failure_request`).
    """

    def __init__(
        self,
        url: str,
        u_min: np.ndarray,
        u_max: np.ndarray,
        queue: FailureQueue,
        counters: LinkCounters,
        transport: Transport | None = None,
        key: bytes | None = None,
        allow_inject: bool = False,
        gps_available: bool = False,
    ) -> None:
        if transport is None and not any(url.startswith(prefix) for prefix in ("udpout:", "udpin:", "udp:")):
            raise ValueError(f"connection URL must be udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
        if u_min.ndim != 1 or u_min.shape != u_max.shape or u_min.shape[0] % 2:
            raise ValueError(f"u_min and u_max must have one shape (2n,), got {u_min.shape} and {u_max.shape}")
        if not 2 <= u_min.shape[0] <= MAX_ACTUATORS:
            raise ValueError(f"the link carries 2..{MAX_ACTUATORS} actuators, the vehicle has {u_min.shape[0]}")
        self._n = u_min.shape[0] // 2
        self._u_min = u_min
        self._u_max = u_max
        self._queue = queue
        self.counters = counters
        self.allow_inject = allow_inject
        self.transport: Transport = UdpTransport(url) if transport is None else transport
        self.codec = Codec(PLANT_SYSID, PLANT_COMPID, key=key)
        self.codec.prepare(*SIM_LINK_MESSAGES)
        self._gps_available = gps_available
        self._pending_state: list[tuple[type, tuple[Any, ...]]] | None = None
        self.expected_time_usec: int | None = None
        self.answer: ActuatorAnswer | None = None

    def close(self) -> None:
        """Close the socket."""
        self.transport.close()

    # ---------------------------------------------------------------- sending

    def send_state(self, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                   frame: SensorFrame | None = None) -> None:
        """Send the messages of one step (:func:`step_values`; the last one completes the step) as one datagram.

        The values are kept so that :meth:`resend_state` sends exactly the same content (re-encoded and
        re-signed: a fresh sequence number and signing timestamp).
        """
        self._pending_state = step_values(self._n, time_usec, state, actuator_position, frame)
        self._send_pending()
        self.counters.states_sent += 1

    def resend_state(self) -> None:
        """Send the last state again (same time_usec, same content)."""
        if self._pending_state is None:
            raise RuntimeError("no state has been sent yet")
        self._send_pending()
        self.counters.resends += 1

    def _send_pending(self) -> None:
        assert self._pending_state is not None
        # a fresh sequence number and signature each time, a re-send too
        self.transport.send(b"".join(self.codec.encode_all(self._pending_state)))

    def _send_ack(self, command: int, result: int, target_system: int, target_component: int) -> None:
        self.transport.send(self.codec.encode(mavlink2.MAVLink_command_ack_message, command, result, 0, 0,
                                              target_system, target_component))

    # ---------------------------------------------------------------- receiving

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for traffic, then dispatch everything that has arrived (each datagram on
        its own: a truncated or corrupt frame never costs the next datagram)."""
        transport = self.transport
        if timeout_s > 0.0:
            transport.wait(timeout_s)
        while True:
            got = transport.receive()
            if got is None:
                return
            data, address = got
            pinned = transport.peer
            from_fcs_address = pinned is None or address == pinned
            frames = self.codec.parse(data)  # signing first: a forged frame counts as such from any address
            for frame in frames:
                from_fcs = from_fcs_address and (frame.sysid, frame.compid) == (FCS_SYSID, FCS_COMPID)
                if not from_fcs and not (self.allow_inject and frame.msgid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG):
                    self.counters.foreign += 1
                    LOGGER.debug("frame from %s ids %d/%d dropped (the FCS is %s)", address, frame.sysid,
                                 frame.compid, pinned)
                    continue
                if from_fcs and pinned is None:
                    transport.peer = pinned = address  # udpin: the first frame of the FCS pins its address
                    LOGGER.info("FCS pinned at %s", address)
                self.dispatch_frame(frame)
            self.sync_counters()

    def sync_counters(self) -> None:
        """Copy the codec's and the lossy transport's counts into ``counters``."""
        rx, c = self.codec.rx, self.counters
        c.bad_packets = rx.malformed + rx.unknown
        c.malformed, c.unknown = rx.malformed, rx.unknown
        c.unsigned, c.bad_signature, c.replayed = rx.unsigned, rx.bad_signature, rx.replayed
        if isinstance(self.transport, LossyTransport):
            c.loss_dropped_out, c.loss_dropped_in = self.transport.dropped_out, self.transport.dropped_in

    def dispatch_frame(self, frame: Frame) -> None:
        """Judge one received frame: the entry point for inbound traffic (the per-step answer is read from the
        frame's field values, without building a pymavlink object)."""
        if frame.msgid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            time_usec, controls, mode, _ = frame.fields()
            self._on_actuator_controls(time_usec, controls, mode)
        else:
            self.dispatch(frame.message())

    def dispatch(self, message: Any) -> None:
        """Judge one received pymavlink message (the handlers of :meth:`dispatch_frame`)."""
        kind = message.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self._on_actuator_controls(message.time_usec, message.controls, message.mode)
        elif kind == "COMMAND_LONG":
            self._on_command_long(message)
        else:
            LOGGER.debug("unexpected %s dropped", kind)
            self.counters.unexpected += 1

    def _on_actuator_controls(self, time_usec: int, all_controls: Any, mode: int) -> None:
        values = all_controls[: 2 * self._n]
        if not all(map(math.isfinite, values)):
            LOGGER.debug("non-finite HIL_ACTUATOR_CONTROLS for t=%d us rejected", time_usec)
            self.counters.rejected_nonfinite += 1
            return
        if self.expected_time_usec is not None and time_usec != self.expected_time_usec:
            LOGGER.debug("answer for t=%d us ignored (waiting for %d)", time_usec, self.expected_time_usec)
            self.counters.stale_answers += 1
            return
        if max(map(abs, values)) > 1.0 + CONTROL_CLIP_TOLERANCE:
            self.counters.clipped_controls += 1
        controls = np.array(values, dtype=float)
        armed = bool(mode & ARMED_FLAG)
        if not armed:
            self.counters.disarmed_answers += 1
        self.counters.answers += 1
        controls.flags.writeable = False
        self.answer = ActuatorAnswer(int(time_usec), controls, armed)

    def _on_command_long(self, message: Any) -> None:
        if message.target_system not in (0, PLANT_SYSID) or message.target_component not in (0, PLANT_COMPID):
            LOGGER.debug("COMMAND_LONG for %d/%d dropped", message.target_system, message.target_component)
            self.counters.unexpected += 1
            return
        sender = (message.get_srcSystem(), message.get_srcComponent())
        if message.command != mavlink2.MAV_CMD_INJECT_FAILURE:
            self.counters.commands_unsupported += 1
            self._send_ack(message.command, mavlink2.MAV_RESULT_UNSUPPORTED, *sender)
            return
        target = message.param6
        if not (math.isnan(target) or target == 0.0):
            self.counters.failures_rejected += 1
            LOGGER.warning("INJECT_FAILURE with param6=%r (not physical) denied", target)
            self._send_ack(message.command, mavlink2.MAV_RESULT_DENIED, *sender)
            return
        try:
            request = make_failure_request(
                message.param1, message.param2, message.param3, message.param4, message.param5,
                self._u_min, self._u_max, self._gps_available,
            )
        except FailureRequestError as exc:
            self.counters.failures_rejected += 1
            LOGGER.warning("INJECT_FAILURE rejected: %s", exc)
            self._send_ack(message.command, exc.result, *sender)
            return
        self._queue.push(request)
        self.counters.failures_accepted += 1
        LOGGER.info("failure accepted: %s", request)
        self._send_ack(message.command, mavlink2.MAV_RESULT_ACCEPTED, *sender)


@dataclass
class LoopSettings:
    """What both loops share."""

    u_min: np.ndarray
    u_max: np.ndarray
    initial_u: np.ndarray
    duration_s: float | None = None
    resend_timeout_s: float = DEFAULT_RESEND_TIMEOUT_S
    resend_min_s: float = DEFAULT_RESEND_MIN_S

    def __post_init__(self) -> None:
        n2 = self.u_min.shape[0]
        for name in ("u_min", "u_max", "initial_u"):
            value = getattr(self, name)
            if value.shape != (n2,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be a finite array of shape ({n2},)")
        if n2 % 2:
            raise ValueError(f"actuator vectors have an even length 2n, got {n2}")
        if not np.all(self.u_max > self.u_min):
            raise ValueError("u_max must exceed u_min for every actuator")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s >= 0.0):
            raise ValueError(f"duration must be a finite number of seconds >= 0, got {self.duration_s!r}")
        if not (math.isfinite(self.resend_timeout_s) and self.resend_timeout_s > 0.0):
            raise ValueError(f"resend timeout must be > 0 s, got {self.resend_timeout_s!r}")
        if not (math.isfinite(self.resend_min_s) and 0.0 < self.resend_min_s <= self.resend_timeout_s):
            raise ValueError(f"the shortest resend timeout must be in (0, {self.resend_timeout_s:g}] s, "
                             f"got {self.resend_min_s!r}")

    @property
    def n_thrusters(self) -> int:
        """n (the actuator vectors have 2n entries)."""
        return self.u_min.shape[0] // 2

    @property
    def total_steps(self) -> int | None:
        """Number of steps to integrate, None to run until stopped."""
        if self.duration_s is None:
            return None
        return round(self.duration_s / STEP_S)


class ResendTimer:
    """The lockstep re-send timeout, matched to the link (docs/decisions/wire.md WIR-16).

    RTO = ``factor`` x the median of the last ``window`` state -> answer round trips, clamped into
    [``min_s``, ``max_s``]; the n-th re-send of one state waits RTO * 2^n (at most ``max_s``), so a slow or absent
    FCS is asked ever less often. Round trips of re-sent states are not sampled (Karn's rule). A median, not
    RFC 6298's mean + 4 deviations: on a loaded machine the round trips are heavy-tailed (scheduling), and a
    timeout set by the tail makes every lost datagram cost many steps; a late answer only costs a duplicate.
    """

    def __init__(self, min_s: float, max_s: float, initial_s: float = INITIAL_RESEND_S, factor: float = 2.0,
                 window: int = 32) -> None:
        self.min_s = min_s
        self.max_s = max_s
        self.factor = factor
        self._rtts: collections.deque[float] = collections.deque(maxlen=window)
        self.rto_s = min(max(initial_s, min_s), max_s)

    def timeout_s(self, attempt: int) -> float:
        """How long to wait after the ``attempt``-th send of a state (0 = the first)."""
        return min(self.rto_s * (1 << min(attempt, 16)), self.max_s)

    def sample(self, rtt_s: float) -> None:
        """A round trip of a state answered at its first send."""
        self._rtts.append(rtt_s)
        ordered = sorted(self._rtts)
        self.rto_s = min(max(self.factor * ordered[len(ordered) // 2], self.min_s), self.max_s)


def command_from_answer(answer: ActuatorAnswer, held_u: np.ndarray, settings: LoopSettings) -> np.ndarray:
    """The SI actuator command for an answer: denormalised with the plant's own limits; when not armed,
    every thrust command is 0 N and the tilts hold their last command (docs/architecture.md §5)."""
    u_cmd = denormalise_controls(answer.controls, settings.u_min, settings.u_max)
    if not answer.armed:
        n = settings.n_thrusters
        u_cmd[:n] = 0.0
        u_cmd[n:] = held_u[n:]
    return u_cmd


def _apply_due(plant: PlantLike, queue: FailureQueue, step_time_usec: int, counters: LinkCounters,
               sensors: SensorSuite | None = None) -> None:
    for request in queue.pop_due(step_time_usec):
        try:
            if request.unit == "gps":
                if sensors is None:
                    raise ValueError("no sensors")
                sensors.inject_gps(int(request.kind), request.factor)
            else:
                plant.inject(request.unit, request.kind, request.instance, request.factor)
        except ValueError as exc:
            counters.failures_rejected += 1
            LOGGER.error("failure %s could not be applied: %s", request, exc)
            continue
        counters.failures_applied += 1
        LOGGER.info("failure applied at t=%.2f s: %s", step_time_usec * 1e-6, request)


def _frame(sensors: SensorSuite | None, step: int, plant: PlantLike, state: np.ndarray) -> SensorFrame | None:
    """The sensor frame of a step (None without sensors); drawn once per step, before it is sent."""
    if sensors is None:
        return None
    return sensors.sample(step, state, plant.state_derivative())


def _integrate(
    plant: PlantLike,
    u_cmd: np.ndarray,
    time_usec: int,
    state: np.ndarray,
    actuator_position: np.ndarray,
    recorder: StepRecorder | None,
) -> None:
    """One 10 ms step; the truth-log row holds the state as sent, the command as the plant applied it and
    the failures in force during the step."""
    failure_code = plant.failure_code
    physical = plant.actuator_physical
    plant.step(u_cmd, STEP_S)
    if recorder is not None:
        recorder.append(time_usec * 1e-6, state, actuator_position, plant.actuator_command, failure_code, physical)


def run_lockstep(
    plant: PlantLike,
    endpoint: PlantEndpoint,
    queue: FailureQueue,
    settings: LoopSettings,
    pacer: LockstepPacer,
    clock: Clock,
    stop: threading.Event,
    recorder: StepRecorder | None = None,
    sensors: SensorSuite | None = None,
) -> LinkCounters:
    """Lockstep: the plant owns time; step k is integrated only after the answer carrying its time_usec.

    Each step k: apply failures due at t_k; send the state of step k; wait for the answer, re-sending the
    same state after the :class:`ResendTimer`'s timeout (a few ms on loopback, backing off up to
    ``resend_timeout_s``); apply failures that arrived meanwhile with an effect
    time <= t_k (NaN or past: at once); integrate one 10 ms step with the command held. Simulation time
    starts with the first answer (the FCS answers only once armed). Ends after ``duration_s`` of simulated
    time or when ``stop`` is set (between steps or while waiting).
    """
    counters = endpoint.counters
    total_steps = settings.total_steps
    held_u = settings.initial_u.copy()
    timer = ResendTimer(settings.resend_min_s, settings.resend_timeout_s)
    started_s = clock.now_s()
    step = 0
    while not stop.is_set() and (total_steps is None or step < total_steps):
        time_usec = step * STEP_USEC
        _apply_due(plant, queue, time_usec, counters, sensors)
        pacer.wait_for_step(step)
        state = np.array(plant.state, dtype=float)
        actuator_position = np.array(plant.actuator_position, dtype=float)
        endpoint.expected_time_usec = time_usec
        endpoint.answer = None
        endpoint.send_state(time_usec, state, actuator_position, _frame(sensors, step, plant, state))
        sent_s = clock.now_s()
        attempt = 0
        deadline_s = sent_s + timer.timeout_s(attempt)
        # no poll(0.0) first: the first wait returns at once when something is there, and dispatches the same
        while endpoint.answer is None and not stop.is_set():
            now_s = clock.now_s()
            if now_s >= deadline_s:
                endpoint.resend_state()
                attempt += 1
                deadline_s = now_s + timer.timeout_s(attempt)
                continue
            endpoint.poll(min(deadline_s - now_s, WAIT_SLICE_S))
        answer = endpoint.answer
        if answer is not None and attempt == 0 and step > 0:
            timer.sample(clock.now_s() - sent_s)
        if answer is None:
            break
        if step == 0:
            pacer.start(0)
            started_s = clock.now_s()
            LOGGER.info("simulation time started (first answer received)")
        _apply_due(plant, queue, time_usec, counters, sensors)
        u_cmd = command_from_answer(answer, held_u, settings)
        _integrate(plant, u_cmd, time_usec, state, actuator_position, recorder)
        held_u = u_cmd
        step += 1
        counters.steps = step
    if step > 0:
        counters.run_wall_us = int(round((clock.now_s() - started_s) * 1e6))
    endpoint.expected_time_usec = None
    endpoint.sync_counters()
    return counters


def run_realtime(
    plant: PlantLike,
    endpoint: PlantEndpoint,
    queue: FailureQueue,
    settings: LoopSettings,
    ticker: RealTimeTicker,
    stop: threading.Event,
    recorder: StepRecorder | None = None,
    sensors: SensorSuite | None = None,
) -> LinkCounters:
    """Real time: integrate on the wall clock with absolute 10 ms deadlines and never block on the FCS.

    Each tick k: dispatch whatever has arrived; apply failures due at t_k; send the state of step k;
    integrate with the newest valid command received (the last one held when none arrived; the initial
    actuator positions before the first); sleep until the deadline of tick k + 1 (inside the clock).
    """
    counters = endpoint.counters
    total_steps = settings.total_steps
    held_u = settings.initial_u.copy()
    endpoint.expected_time_usec = None
    endpoint.answer = None
    ticker.start()
    step = 0
    while not stop.is_set() and (total_steps is None or step < total_steps):
        time_usec = step * STEP_USEC
        endpoint.poll(0.0)
        _apply_due(plant, queue, time_usec, counters, sensors)
        state = np.array(plant.state, dtype=float)
        actuator_position = np.array(plant.actuator_position, dtype=float)
        endpoint.send_state(time_usec, state, actuator_position, _frame(sensors, step, plant, state))
        if endpoint.answer is not None:
            held_u = command_from_answer(endpoint.answer, held_u, settings)
            endpoint.answer = None
        _integrate(plant, held_u, time_usec, state, actuator_position, recorder)
        step += 1
        counters.steps = step
        ticker.wait_for_tick(step)
        counters.overruns = ticker.overruns
    endpoint.sync_counters()
    return counters
