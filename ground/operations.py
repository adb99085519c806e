"""What the ground station does on a link, for ``vtol-gcs`` and ``vtol-sim``: upload an ACM timeline (each timed
setpoint confirmed by SP_QUEUED, failures acknowledged), arm and disarm, set a mode, inject a failure, wait for the
FCS to hear the plant, read the FCS's setpoint limits, and take a status snapshot."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from plumbing.control_period import CONTROL_PERIOD_S
from ground.acm import (
    Acm,
    CUSTOM_MODES,
    FAILURE_TARGETS,
    FAILURE_TYPES,
    FAILURE_UNITS,
    FailureEvent,
    ModeEvent,
    ParamEvent,
)
from ground.acm_messages import failure_params, setpoint_messages
from ground.constraints import working_set_status
from ground.faults import decode_faults
from ground.limits import SetpointLimits, from_params
from ground.link import GroundLink
from ground.link_messages import LinkError
from plumbing.dialect import mavlink2

LOG = logging.getLogger(__name__)
MODE_NAMES = {value: name for name, value in CUSTOM_MODES.items()}
SP_QUEUED = "SP_QUEUED"
TIMELINE_LEAD_S = 1.0
LINK_LOST_S = 2.0
"""`status` marks the view stale after this long without a packet from the FCS (it heartbeats at 1 Hz at least)."""


# ---------------------------------------------------------------------------------------------- operations
@dataclass(frozen=True)
class UploadReport:
    """What :func:`upload_timeline` did."""

    setpoints_queued: int
    setpoints_immediate: int
    failures: int
    params: int
    modes: int
    resends: int
    time_offset_s: float


def read_queued(link: GroundLink) -> int:
    """SP_QUEUED, the number of setpoints the FCS holds for a later effect time."""
    return int(round(link.param_read(SP_QUEUED).value))


def upload_timeline(
    link: GroundLink,
    acm: Acm,
    *,
    time_offset_s: float = 0.0,
    retries: int = 3,
    say: Callable[[str], None] = LOG.info,
) -> UploadReport:
    """Upload a whole ACM timeline to the FCS before its effect times (architecture §5: reproducible runs).

    Order: mode and param events (t = 0, applied at once), immediate setpoints (t = 0), then the timed setpoints
    one by one, each confirmed by reading SP_QUEUED (re-sent while the count is short), then the failure events
    (MAV_CMD_INJECT_FAILURE with param5 = effect time), each acknowledged. ``time_offset_s`` shifts every effect
    time (for an FCS whose clock already runs); events then must not be at t = 0 unless they are mode/param.

    Raises
    ------
    LinkError
        A refused or unanswered command, a setpoint the FCS does not accept (with its STATUSTEXT reason), or an
        FCS that already holds queued setpoints.
    """
    if time_offset_s < 0.0 or not math.isfinite(time_offset_s):
        raise ValueError(f"time_offset_s must be finite and >= 0 (got {time_offset_s})")
    modes = params = 0
    for i, event in enumerate(acm.events):
        if isinstance(event, ModeEvent):
            set_mode(link, event.mode)
            say(f"event[{i}]: mode {MODE_NAMES[event.mode]}")
            modes += 1
        elif isinstance(event, ParamEvent):
            answer = link.param_set(event.name, event.value)
            say(f"event[{i}]: {event.name} = {answer.value:g}")
            params += 1

    baseline = read_queued(link)
    if baseline != 0:
        raise LinkError(f"the FCS already holds {baseline} queued setpoints (SP_QUEUED); restart it for a clean run")
    held = 0  # SP_QUEUED as last read (setpoints the FCS holds)
    queued = 0
    immediate = 0
    resends = 0
    for setpoint in setpoint_messages(acm, time_offset_s=time_offset_s):
        message = setpoint.message
        is_queued = setpoint.queued
        mark = len(link.statustexts())
        # A timed setpoint must raise SP_QUEUED by exactly one. An at-once one (t = 0, before arming) is either
        # applied at once or held for the first control step: one more or unchanged, never re-sent.
        allowed = (held + 1,) if is_queued else (held, held + 1)
        for attempt in range(retries + 1):
            link.send(message)
            count = read_queued(link)
            if count in allowed:
                break
            rejected = _rejection(link.statustexts()[mark:])
            if rejected:
                raise LinkError(f"event[{setpoint.event_index}] ({setpoint.description}) rejected by the FCS: {rejected}")
            if count > max(allowed):
                raise LinkError(
                    f"event[{setpoint.event_index}] ({setpoint.description}): SP_QUEUED is {count}, expected "
                    f"{max(allowed)}: another ground station is queueing setpoints"
                )
            resends += 1
            LOG.debug("SP_QUEUED %d < %d after event[%d]; re-sending (attempt %d)", count, held + 1,
                      setpoint.event_index, attempt + 1)
        else:
            raise LinkError(
                f"event[{setpoint.event_index}] ({setpoint.description}) not accepted: SP_QUEUED stayed at {count} "
                f"after {retries + 1} attempts"
            )
        rejected = _rejection(link.statustexts()[mark:])
        if rejected:
            raise LinkError(f"event[{setpoint.event_index}] ({setpoint.description}) rejected by the FCS: {rejected}")
        held = count
        if is_queued:
            queued += 1
        else:
            immediate += 1
        when = f"t = {setpoint.t_s:g} s" if is_queued else "at once"
        say(f"event[{setpoint.event_index}]: {setpoint.description} ({when}; SP_QUEUED = {count})")

    failures = 0
    for i, event in enumerate(acm.events):
        if isinstance(event, FailureEvent):
            shifted = FailureEvent(
                t_s=event.t_s + time_offset_s, unit=event.unit, failure_type=event.failure_type,
                instance=event.instance, factor=event.factor, target=event.target,
            )
            inject_failure(link, shifted)
            say(f"event[{i}]: {describe_failure(shifted)} (acknowledged)")
            failures += 1
    return UploadReport(queued, immediate, failures, params, modes, resends, time_offset_s)


def _rejection(texts: Sequence[object]) -> str:
    for text in texts:
        if "reject" in text.text.lower():
            return text.text
    return ""


FORCE_DISARM_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 forcing a disarm (MAVLink convention)


def arm(link: GroundLink, armed: bool = True, *, force: bool = False, busy_timeout_s: float = 5.0,
        busy_retry_s: float = 0.02) -> None:
    """MAV_CMD_COMPONENT_ARM_DISARM, acknowledged (in lockstep, simulation time starts at arm).

    The FCS refuses a disarm while armed (the vehicle is airborne) unless ``force``: it then ramps the thrusts to
    0 at their rate limits before it disarms. It refuses an arm for now (TEMPORARILY_REJECTED) while it has heard no
    plant (just after start-up, or a plant with another key): that is retried every ``busy_retry_s`` (as often as a
    waiting lockstep plant re-sends its first state, docs/decisions/wire.md WIR-26) for up to
    ``busy_timeout_s``, then raised with the FCS's reason.
    """
    params = (1.0,) if armed else (0.0, FORCE_DISARM_MAGIC if force else 0.0)
    deadline = time.monotonic() + busy_timeout_s
    while True:
        ack = link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, params)
        if not armed or ack.result != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() >= deadline:
            break
        link.wait_until(lambda: False, busy_retry_s)
    link.require_accepted(ack, "arm" if armed else "disarm" + (" --force" if force else ""))


def set_mode(link: GroundLink, mode: int) -> None:
    """MAV_CMD_DO_SET_MODE with param2 = custom mode (0 position, 1 velocity), acknowledged."""
    ack = link.command_long(
        mavlink2.MAV_CMD_DO_SET_MODE, (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode))
    )
    link.require_accepted(ack, f"mode {MODE_NAMES[mode] if mode in MODE_NAMES else mode}")


def inject_failure(link: GroundLink, event: FailureEvent, *, busy_timeout_s: float = 30.0,
                   busy_retry_s: float = 0.2) -> None:
    """MAV_CMD_INJECT_FAILURE (param5 = effect time), acknowledged.

    MAV_RESULT_TEMPORARILY_REJECTED (e.g. the FCS has not heard the plant yet, just after start-up) is retried
    every ``busy_retry_s`` for up to ``busy_timeout_s``; any other refusal raises at once.
    """
    deadline = time.monotonic() + busy_timeout_s
    while True:
        ack = link.command_long(mavlink2.MAV_CMD_INJECT_FAILURE, failure_params(event))
        if ack.result != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() >= deadline:
            break
        LOG.debug("%s temporarily rejected; retrying", describe_failure(event))
        link.wait_until(lambda: False, busy_retry_s)
    link.require_accepted(ack, describe_failure(event))


PLANT_POLL_S = 0.01
"""How often :func:`wait_plant` asks the FCS again (s): the most the wait adds once the plant is up."""


def wait_plant(link: GroundLink, timeout_s: float, *, poll_s: float = PLANT_POLL_S,
               alive: Callable[[], None] = lambda: None) -> int:
    """Until the FCS hears the plant on the simulation link: its SYS_STATUS (MAV_CMD_REQUEST_MESSAGE) reports the
    motor outputs (MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS) healthy. Asked every ``poll_s`` for up to ``timeout_s``;
    ``alive()`` runs before each request (``vtol-sim``: it raises when a process has died). Returns the number of
    requests.

    Until then the FCS answers a failure it forwards to the plant TEMPORARILY_REJECTED, with a STATUSTEXT;
    waiting first makes the upload go the same way in every run (docs/decisions/ground.md GND-6). Meant
    for an FCS that has not flown yet: before the first arm nothing else clears that bit (failure detection runs
    only while armed).

    Raises
    ------
    LinkError
        The bit still clear after ``timeout_s`` (the message says what was waited for), or the request refused or
        not answered.
    """
    if not (math.isfinite(timeout_s) and timeout_s >= 0.0) or not poll_s > 0.0:
        raise ValueError(f"timeout_s must be finite and >= 0 and poll_s > 0 (got {timeout_s}, {poll_s})")
    motors = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    deadline = time.monotonic() + timeout_s
    requests = 0
    while True:
        alive()
        status = link.request_message("SYS_STATUS")
        requests += 1
        if status.onboard_control_sensors_health & motors:
            return requests
        if time.monotonic() >= deadline:
            raise LinkError(
                f"the FCS has not heard the plant on the simulation link within {timeout_s:g} s (its SYS_STATUS "
                "reports the motor outputs, MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, unhealthy after "
                f"{requests} requests): the failures of the timeline are forwarded to the plant")
        link.wait_until(lambda: False, poll_s, poll_s=poll_s)


def describe_failure(event: FailureEvent) -> str:
    """Human-readable failure command."""
    unit = {v: k for k, v in FAILURE_UNITS.items()}[event.unit]
    kind = {v: k for k, v in FAILURE_TYPES.items()}[event.failure_type]
    target = {v: k for k, v in FAILURE_TARGETS.items()}[event.target]
    which = "all" if event.instance == 0 else str(event.instance)
    factor = f" factor {event.factor:g}" if kind in ("wrong", "slow") else ""
    when = "at once" if event.t_s <= 0.0 else f"at t = {event.t_s:g} s"
    return f"{unit} {which} {kind}{factor} {when} ({target})"


def fcs_limits(link: GroundLink) -> SetpointLimits:
    """The setpoint ranges the FCS publishes (read-only LIM_* parameters).

    Raises
    ------
    LinkError
        When the FCS does not answer them.
    """
    return from_params(lambda name: link.param_read(name).value)


def timeline_offset(link: GroundLink) -> float:
    """Effect-time shift for a timeline uploaded to an FCS whose clock may already run: 0 before any telemetry
    (lockstep FCS not armed yet), otherwise the FCS time plus a lead, rounded up to a control step."""
    now_s = link.fcs_time_s
    if now_s <= 0.0:
        return 0.0
    return math.ceil((now_s + TIMELINE_LEAD_S) / CONTROL_PERIOD_S) * CONTROL_PERIOD_S


# ---------------------------------------------------------------------------------------------- status view
def status_snapshot(link: GroundLink, *, link_lost_s: float = LINK_LOST_S) -> str:
    """One screen of the FCS's state, from the newest telemetry (marked stale after ``link_lost_s`` of silence)."""
    silent_s = link.fcs_silent_s
    lines = [f"FCS at {link.fcs_address[0]}:{link.fcs_address[1]}" if link.fcs_address else "FCS: not seen",
             f"FCS time: {link.fcs_time_s:.2f} s"]
    if silent_s is not None and silent_s > link_lost_s:
        # Everything below is the last thing heard, not the FCS's state now.
        lines[0] += f"   LINK LOST: nothing from the FCS for {silent_s:.1f} s (values below are stale)"

    hb = link.fcs_heartbeat
    if hb is not None:
        mode = MODE_NAMES[hb.custom_mode] if hb.custom_mode in MODE_NAMES else f"custom {hb.custom_mode}"
        armed = bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        state_enum = mavlink2.enums["MAV_STATE"]
        state = state_enum[hb.system_status].name if hb.system_status in state_enum else str(hb.system_status)
        lines.append(f"mode: {mode}   armed: {'yes' if armed else 'no'}   state: {state}")
    else:
        lines.append("mode: -   armed: -   state: -")
    att = link.latest("ATTITUDE")
    pos = link.latest("LOCAL_POSITION_NED")
    pt = link.latest("POSITION_TARGET_LOCAL_NED")
    at = link.latest("ATTITUDE_TARGET")
    if pos is not None:
        lines.append(f"position: x {pos.x:9.3f} m  h {-pos.z:9.3f} m  vx {pos.vx:7.3f} m/s  vz {pos.vz:7.3f} m/s")
    if att is not None:
        lines.append(f"attitude: theta {math.degrees(att.pitch):7.3f} deg  q {math.degrees(att.pitchspeed):7.3f} deg/s")
    if pt is not None:
        lines.append(f"reference: x {pt.x:9.3f} m  h {-pt.z:9.3f} m  vx {pt.vx:7.3f} m/s  vz {pt.vz:7.3f} m/s")
    if at is not None:
        theta_ref = 2.0 * math.atan2(at.q[2], at.q[0])
        lines.append(f"reference: theta {math.degrees(theta_ref):7.3f} deg  q {math.degrees(at.body_pitch_rate):7.3f} deg/s")
    aos = link.latest("ACTUATOR_OUTPUT_STATUS")
    n_act = int(aos.active) if aos is not None else 0
    if aos is not None:
        n = n_act // 2
        thrusts = " ".join(f"{v:6.3f}" for v in aos.actuator[:n])
        tilts = " ".join(f"{math.degrees(v):7.2f}" for v in aos.actuator[n:n_act])
        lines.append(f"actuators: T [N] {thrusts}   Gamma [deg] {tilts}")
    tau_c = link.latest("DEBUG_VECT", "TAU_C")
    tau_a = link.latest("DEBUG_VECT", "TAU_A")
    if tau_c is not None and tau_a is not None:
        lines.append(f"tau_c: F_X {tau_c.x:8.3f} N  F_Z {tau_c.y:8.3f} N  M {tau_c.z:8.4f} N m")
        lines.append(f"tau_a: F_X {tau_a.x:8.3f} N  F_Z {tau_a.y:8.3f} N  M {tau_a.z:8.4f} N m")
    ca_iter = link.latest("NAMED_VALUE_INT", "CA_ITER")
    wset = link.latest("NAMED_VALUE_INT", "CA_WSET")
    wrate = link.latest("NAMED_VALUE_INT", "CA_WRATE")
    if ca_iter is not None:
        lines.append(f"CA iterations: {ca_iter.value}")
    if wset is not None and n_act:
        status, rate = working_set_status(np.array([wset.value]), np.array([wrate.value if wrate else 0]), n_act)
        marks = " ".join(
            ("+" if s > 0 else "-" if s < 0 else "0") + ("r" if r else "") for s, r in zip(status[0], rate[0])
        )
        lines.append(f"working set (T..., Gamma...; r = rate bound): {marks}")
    faults = link.latest("NAMED_VALUE_INT", "FAULTS")
    if faults is not None:
        names = decode_faults(faults.value)
        lines.append(f"faults: {', '.join(names) if names else 'none'}")
    texts = link.statustexts()[-3:]
    for text in texts:
        lines.append(f"statustext: {text.text}")
    return "\n".join(lines)


class FlightWatch:
    """While a flight is watched: what was lost, if anything, judged on the station's monotonic clock.

    Lost when, for longer than ``timeout_s``: no packet came from the FCS (it died or hangs), or the FCS's clock
    stood still while it was heard (no plant: a lockstep FCS steps only on the plant's states), or the FCS
    reported STATE_STALE (real time: no usable plant state). Times are passed in, so it is tested without a clock.
    """

    def __init__(self, timeout_s: float, now_s: float) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s must be finite and > 0 (got {timeout_s})")
        self.timeout_s = timeout_s
        self._fcs_time_s = -math.inf
        self._clock_moved_s = now_s
        self._stale_since_s: float | None = None

    def check(self, now_s: float, fcs_silent_s: float | None, fcs_time_s: float, stale: bool) -> str | None:
        """What was lost (one line naming it), or None while the flight goes on."""
        if fcs_silent_s is not None and fcs_silent_s > self.timeout_s:
            return f"lost the FCS: no packet from it for {fcs_silent_s:.1f} s (--timeout {self.timeout_s:g} s)"
        if fcs_time_s > self._fcs_time_s:
            self._fcs_time_s = fcs_time_s
            self._clock_moved_s = now_s
        elif now_s - self._clock_moved_s > self.timeout_s:
            return (f"lost the plant: the FCS's clock stood at {fcs_time_s:.2f} s for {now_s - self._clock_moved_s:.1f}"
                    f" s while the FCS was heard (no plant on its simulation link?)")
        if not stale:
            self._stale_since_s = None
        elif self._stale_since_s is None:
            self._stale_since_s = now_s
        elif now_s - self._stale_since_s > self.timeout_s:
            return (f"lost the plant's state: the FCS has reported STATE_STALE for {now_s - self._stale_since_s:.1f}"
                    f" s (no usable state from the plant)")
        return None


def state_stale(link: GroundLink) -> bool:
    """Whether the FCS's newest FAULTS carries STATE_STALE."""
    faults = link.latest("NAMED_VALUE_INT", "FAULTS")
    return faults is not None and "STATE_STALE" in decode_faults(faults.value)
