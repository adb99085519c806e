"""``vtol-gcs`` (also ``python -m ground.gcs``): the ground station's command line.

Subcommands (each takes ``--instance N``: ground link on 127.0.0.1:14550 + 10 N; ``--port P`` overrides it)::

    status [--once]                          live one-screen view (mode, armed, references, actuators, faults, CA)
    arm | disarm [--force]                   in flight the FCS refuses a disarm unless forced (thrusts ramp to 0)
    mode position|velocity
    setpoint position [--x-m X] [--h-m H] [--rate R] [--at-s T]
    setpoint velocity (--v V --lambda-deg L | --vx VX --vz VZ) [--at-s T]
    setpoint pitch --theta-deg TH [--rate-deg-s R] [--at-s T]
    acm run NAME|FILE                        upload a timeline (shifted to the FCS's clock if it runs), arm, watch
    fail inject --unit thrust|tilt --type off|stuck|wrong|slow --instance I [--factor F] [--at-s T] [--fcs-only]
    fail clear --unit thrust|tilt --instance I [--at-s T] [--fcs-only]
    param list | param get NAME | param set NAME VALUE
    record FILE [--duration-s S]             record the ground link to a tlog

Every command waits for its COMMAND_ACK or PARAM_VALUE (setpoints: a SP_QUEUED round trip, which the FCS
answers only after it has processed the setpoint) with a timeout and retries, prints the outcome and exits
non-zero with the reason on failure (exit 1; 2 for bad arguments; 130 when interrupted).

The module also holds the ground-station operations that ``vtol-sim`` reuses: :func:`upload_timeline`,
:func:`arm`, :func:`check_method`, :func:`wait_plant`.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ground.acm import (
    ACM_DIR,
    CUSTOM_MODES,
    FAILURE_TARGETS,
    FAILURE_TYPES,
    FAILURE_UNITS,
    Acm,
    AcmError,
    AcmEvent,
    FailureEvent,
    ModeEvent,
    ParamEvent,
    PitchEvent,
    PositionEvent,
    VelocityEvent,
    effect_time_ms,
    failure_params,
    load_acm,
    pitch_target_message,
    position_target_message,
    resolve_acm,
    setpoint_messages,
    velocity_from_polar,
    velocity_target_message,
)
from ground.analysis import decode_faults, working_set_status
from ground.cli import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    Parser,
    UsageError,
    integer_option,
    parse_args,
)
from ground.limits import SetpointLimits, first_problem, from_params, setpoint_problem
from ground.link import GroundLink, LinkError, command_name
from ground.mav import mavlink2
from ground.wire import KeyFileError, load_key

LOG = logging.getLogger(__name__)
PROG = "vtol-gcs"
METHOD_CODES = {"pinv": 0, "ca1": 1, "ca2": 2, "ca3": 3}
MODE_NAMES = {value: name for name, value in CUSTOM_MODES.items()}
SP_QUEUED = "SP_QUEUED"
CLOCK_GRACE_S = 0.5
"""How long `acm run` waits for time-stamped telemetry before treating the FCS clock as not running (s)."""
TIMELINE_LEAD_S = 1.0
LINK_LOST_S = 2.0
"""`status` marks the view stale after this long without a packet from the FCS (it heartbeats at 1 Hz at least)."""
STEP_S = 0.01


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


def arm(link: GroundLink, armed: bool = True, *, force: bool = False) -> None:
    """MAV_CMD_COMPONENT_ARM_DISARM, acknowledged (in lockstep, simulation time starts at arm).

    The FCS refuses a disarm while armed (the vehicle is airborne) unless ``force``: it then ramps the thrusts to
    0 at their rate limits before it disarms.
    """
    params = (1.0,) if armed else (0.0, FORCE_DISARM_MAGIC if force else 0.0)
    ack = link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, params)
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


def check_method(link: GroundLink, method: str) -> None:
    """Confirm the FCS runs allocator ``method`` (CA_METHOD).

    Raises
    ------
    LinkError
        When CA_METHOD reports another method.
    """
    code = int(round(link.param_read("CA_METHOD").value))
    if code != METHOD_CODES[method]:
        names = {v: k for k, v in METHOD_CODES.items()}
        actual = names[code] if code in names else str(code)
        raise LinkError(f"the FCS runs allocator {actual} (CA_METHOD = {code}), expected {method}")


def timeline_offset(link: GroundLink) -> float:
    """Effect-time shift for a timeline uploaded to an FCS whose clock may already run: 0 before any telemetry
    (lockstep FCS not armed yet), otherwise the FCS time plus a lead, rounded up to a control step."""
    now_s = link.fcs_time_s
    if now_s <= 0.0:
        return 0.0
    return math.ceil((now_s + TIMELINE_LEAD_S) / STEP_S) * STEP_S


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


# ---------------------------------------------------------------------------------------------- CLI
def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (got {text!r})") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number (got {text!r})")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number > 0 (got {text!r})")
    return value


def _nonnegative(text: str) -> float:
    value = _finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0 (got {text!r})")
    return value


_port = integer_option("--port", 1, 65535)


_instance = integer_option("--instance", 0, 5000)


def _common_options(*, with_instance: bool, top: bool) -> argparse.ArgumentParser:
    """Options every subcommand takes. On the top-level parser they carry the defaults; on the subcommands
    they default to SUPPRESS so that ``vtol-gcs --instance 1 arm`` and ``vtol-gcs arm --instance 1`` agree."""
    common = argparse.ArgumentParser(add_help=False)
    default = (lambda value: value) if top else (lambda value: argparse.SUPPRESS)
    flags = ("--instance", "--sitl-instance") if with_instance else ("--sitl-instance",)
    common.add_argument(*flags, dest="sitl_instance", type=_instance, default=default(0),
                        help="SITL instance N (ground port 14550 + 10 N)")
    common.add_argument("--port", type=_port, default=default(None),
                        help="listen on this UDP port instead of the instance's (e.g. behind a MAVProxy --out)")
    common.add_argument("--timeout", type=_positive, default=default(5.0),
                        help="seconds to wait for the FCS heartbeat")
    common.add_argument("--key", type=Path, default=default(None),
                        help="MAVLink 2 signing key file of the FCS (passphrase line, mode 0600)")
    common.add_argument("--log-level", default=default("warning"), choices=("debug", "info", "warning", "error"))
    return common


def build_parser() -> argparse.ArgumentParser:
    """The ``vtol-gcs`` argument parser.

    ``fail inject|clear --instance I`` names the failed thruster (MAV_CMD_INJECT_FAILURE param3), so there the
    SITL instance is given before the subcommand (``vtol-gcs --instance N fail ...``) or as ``--sitl-instance``.
    """
    common = _common_options(with_instance=True, top=False)
    fail_common = _common_options(with_instance=False, top=False)
    parser = Parser(prog=PROG, description="Ground station for the VTOL SITL stack (MAVLink 2 ground link).",
                     parents=[_common_options(with_instance=True, top=True)])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    status = sub.add_parser("status", parents=[common], help="live one-screen view")
    status.add_argument("--once", action="store_true", help="print one snapshot and exit")
    status.add_argument("--period", type=_positive, default=0.5, help="refresh period, s")
    sub.add_parser("arm", parents=[common], help="arm (lockstep: simulation time starts)")
    disarm = sub.add_parser("disarm", parents=[common], help="disarm (refused in flight unless --force)")
    disarm.add_argument("--force", action="store_true",
                        help="force it in flight: the FCS ramps every thrust to 0 at its rate limit, then disarms")
    mode = sub.add_parser("mode", parents=[common], help="switch control mode")
    mode.add_argument("mode", choices=tuple(CUSTOM_MODES))

    setpoint = sub.add_parser("setpoint", parents=[common], help="send a setpoint")
    sp = setpoint.add_subparsers(dest="kind", required=True, parser_class=Parser)
    pos = sp.add_parser("position", parents=[common])
    pos.add_argument("--x-m", type=_finite, default=None)
    pos.add_argument("--h-m", type=_finite, default=None)
    pos.add_argument("--rate", type=_positive, default=None, help="ramp rate, m/s (each given axis)")
    pos.add_argument("--at-s", type=_nonnegative, default=0.0, help="effect time in FCS time (0 = at once)")
    vel = sp.add_parser("velocity", parents=[common])
    vel.add_argument("--v", type=_finite, default=None, help="airspeed V, m/s (signed)")
    vel.add_argument("--lambda-deg", type=_finite, default=None, help="flight-path angle, deg")
    vel.add_argument("--vx", type=_finite, default=None, help="inertial NED vx, m/s")
    vel.add_argument("--vz", type=_finite, default=None, help="inertial NED vz, m/s (down positive)")
    vel.add_argument("--at-s", type=_nonnegative, default=0.0)
    pitch = sp.add_parser("pitch", parents=[common])
    pitch.add_argument("--theta-deg", type=_finite, required=True)
    pitch.add_argument("--rate-deg-s", type=_positive, default=None)
    pitch.add_argument("--at-s", type=_nonnegative, default=0.0)

    acm = sub.add_parser("acm", parents=[common], help="aircraft control manoeuvres")
    acm_sub = acm.add_subparsers(dest="acm_command", required=True, parser_class=Parser)
    acm_run = acm_sub.add_parser("run", parents=[common], help="upload a timeline, arm and watch it")
    acm_run.add_argument("acm", help=f"ACM name (in {ACM_DIR}) or file")
    acm_run.add_argument("--no-wait", action="store_true", help="return after arming")

    fail = sub.add_parser("fail", parents=[common], help="failure injection")
    fail_sub = fail.add_subparsers(dest="fail_command", required=True, parser_class=Parser)
    for name in ("inject", "clear"):
        p = fail_sub.add_parser(name, parents=[fail_common])
        p.add_argument("--unit", choices=tuple(FAILURE_UNITS), required=True)
        if name == "inject":
            p.add_argument("--type", choices=tuple(k for k in FAILURE_TYPES if k != "ok"), required=True)
            p.add_argument("--factor", type=_finite, default=None,
                           help="wrong: effectiveness factor in [0, 2]; slow: rate-limit factor in (0, 1] (required for both)")
        p.add_argument("--instance", dest="failure_instance", type=int, required=True,
                       help="1-based thruster number, 0 = all")
        p.add_argument("--at-s", type=_nonnegative, default=0.0, help="effect time in simulation seconds (0 = now)")
        p.add_argument("--fcs-only", action="store_true", help="declare/clear in the FCS only (param6 = 1)")

    param = sub.add_parser("param", parents=[common], help="parameters")
    param_sub = param.add_subparsers(dest="param_command", required=True, parser_class=Parser)
    param_sub.add_parser("list", parents=[common])
    get = param_sub.add_parser("get", parents=[common])
    get.add_argument("name")
    pset = param_sub.add_parser("set", parents=[common])
    pset.add_argument("name")
    pset.add_argument("value", type=_finite)

    record = sub.add_parser("record", parents=[common], help="record the ground link to a tlog")
    record.add_argument("file", type=Path)
    record.add_argument("--duration-s", type=_positive, default=None, help="stop after this many wall seconds")
    return parser


def _interrupt(signum: int, frame: object) -> None:
    del signum, frame
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``vtol-gcs``; returns the exit code."""
    args = parse_args(build_parser(), argv)
    if isinstance(args, int):
        return args
    if threading.current_thread() is not threading.main_thread():
        return _run(args)
    # SIGTERM ends a command as Ctrl-C does: `record` closes its tlog (valid to the last record) and exits 0.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    try:
        return _dispatch(args)
    except (UsageError, AcmError) as exc:  # bad arguments or ACM file: the same code as vtol-sim gives
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (LinkError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _key(args: argparse.Namespace) -> bytes | None:
    """The signing key of ``--key`` (a bad file is a usage error naming it); None without, after a warning."""
    if args.key is None:
        LOG.warning("no --key: the ground link is not signed")
        return None
    try:
        return load_key(args.key)
    except KeyFileError as exc:
        raise UsageError(str(exc)) from None


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "record":
        return _record(args)
    # Validate everything that can be validated before touching the link.
    acm = load_acm(resolve_acm(args.acm, ACM_DIR)) if args.command == "acm" else None
    setpoint = _setpoint_message(args) if args.command == "setpoint" else None
    # (setpoints and ACMs are checked against the FCS's published limits once the link is up, before sending)
    if args.command == "fail" and args.failure_instance < 0:
        raise UsageError("fail: --instance (the thruster) must be >= 0")
    if args.command == "fail" and args.fail_command == "inject":
        if args.type in ("wrong", "slow") and args.factor is None:
            raise UsageError(f"fail inject --type {args.type} needs --factor (the plant has no default for it)")
        if args.type not in ("wrong", "slow") and args.factor is not None:
            raise UsageError(f"fail inject --type {args.type} takes no --factor")
        if args.type == "wrong" and args.unit != "gps" and not 0.0 <= args.factor <= 2.0:
            raise UsageError(f"fail inject --type wrong: --factor must be in [0, 2] (got {args.factor:g})")
        if args.type == "slow" and not 0.0 < args.factor <= 1.0:
            raise UsageError(f"fail inject --type slow: --factor must be in (0, 1] (got {args.factor:g})")
    with GroundLink(instance=args.sitl_instance, port=args.port, key=_key(args)) as link:
        link.wait_fcs(args.timeout)
        if args.command == "status":
            return _status(link, args)
        if args.command in ("arm", "disarm"):
            arm(link, args.command == "arm", force=args.command == "disarm" and args.force)
            print(f"{args.command}: accepted")
            return EXIT_OK
        if args.command == "mode":
            set_mode(link, CUSTOM_MODES[args.mode])
            print(f"mode {args.mode}: accepted")
            return EXIT_OK
        if args.command == "setpoint":
            message, what, event = setpoint
            reason = setpoint_problem(fcs_limits(link), event)
            if reason is not None:
                raise UsageError(f"setpoint {what}: {reason}: the FCS would refuse it; nothing sent")
            return _setpoint(link, args, message, what)
        if args.command == "acm":
            problem = first_problem(acm, fcs_limits(link))
            if problem is not None:
                raise UsageError(f"{problem}: the FCS would refuse it; nothing sent")
            return _acm_run(link, acm, args)
        if args.command == "fail":
            return _fail(link, args)
        if args.command == "param":
            return _param(link, args)
    raise AssertionError(f"unhandled command {args.command}")


def _status(link: GroundLink, args: argparse.Namespace) -> int:
    if args.once:
        link.wait_until(lambda: link.latest("ACTUATOR_OUTPUT_STATUS") is not None, min(args.timeout, 1.0))
        print(status_snapshot(link))
        return EXIT_OK
    while True:
        sys.stdout.write("\x1b[2J\x1b[H" + status_snapshot(link) + "\n(Ctrl-C to quit)\n")
        sys.stdout.flush()
        time.sleep(args.period)


def _setpoint_message(args: argparse.Namespace) -> tuple[object, str, AcmEvent]:
    """The setpoint message of ``vtol-gcs setpoint ...``, its description and the same setpoint as an ACM event
    (for the limit check); UsageError when incomplete."""
    ms = effect_time_ms(args.at_s)
    if args.kind == "position":
        if args.x_m is None and args.h_m is None:
            raise UsageError("setpoint position needs --x-m and/or --h-m")
        message = position_target_message(
            time_boot_ms=ms, x_m=args.x_m, h_m=args.h_m,
            x_rate_m_per_s=args.rate if args.x_m is not None else None,
            h_rate_m_per_s=args.rate if args.h_m is not None else None,
        )
        what = "position" + (f" x {args.x_m:g} m" if args.x_m is not None else "") + (
            f" h {args.h_m:g} m" if args.h_m is not None else "")
        event: AcmEvent = PositionEvent(t_s=args.at_s, x_m=args.x_m, h_m=args.h_m, x_rate_m_per_s=None,
                                        h_rate_m_per_s=None)
    elif args.kind == "velocity":
        polar = args.v is not None or args.lambda_deg is not None
        cartesian = args.vx is not None or args.vz is not None
        if polar == cartesian:
            raise UsageError("setpoint velocity needs either --v and --lambda-deg or --vx and --vz")
        if polar:
            if args.v is None or args.lambda_deg is None:
                raise UsageError("setpoint velocity needs both --v and --lambda-deg")
            vx, vz = velocity_from_polar(args.v, math.radians(args.lambda_deg))
        else:
            if args.vx is None or args.vz is None:
                raise UsageError("setpoint velocity needs both --vx and --vz")
            vx, vz = args.vx, args.vz
        message = velocity_target_message(time_boot_ms=ms, vx_m_per_s=vx, vz_m_per_s=vz)
        what = f"velocity vx {vx:g} m/s vz {vz:g} m/s"
        event = VelocityEvent(t_s=args.at_s, vx_m_per_s=vx, vz_m_per_s=vz)
    else:
        rate = math.radians(args.rate_deg_s) if args.rate_deg_s is not None else None
        message = pitch_target_message(time_boot_ms=ms, theta_rad=math.radians(args.theta_deg), rate_rad_per_s=rate)
        what = f"pitch {args.theta_deg:g} deg"
        event = PitchEvent(t_s=args.at_s, theta_rad=math.radians(args.theta_deg), rate_rad_per_s=rate)
    return message, what, event


def _setpoint(link: GroundLink, args: argparse.Namespace, message: object, what: str) -> int:
    ms = message.time_boot_ms
    before = read_queued(link)
    mark = len(link.statustexts())
    link.send(message)
    queued = read_queued(link)  # answered after the setpoint was processed (one link, in order)
    applied = ms > 0
    if ms == 0:
        # An at-once setpoint may be held for the next control step; its range is judged when it applies, so
        # wait (bounded) for the FCS to take it and watch for a rejection.
        applied = link.wait_until(lambda: read_queued(link) <= before or bool(_rejection(link.statustexts()[mark:])),
                                  min(args.timeout, 2.0), poll_s=0.05)
    rejected = _rejection(link.statustexts()[mark:])
    if rejected:
        print(f"error: setpoint {what} rejected by the FCS: {rejected}", file=sys.stderr)
        return EXIT_FAILED
    if ms > 0:
        print(f"setpoint {what}: queued by the FCS for t = {args.at_s:g} s (SP_QUEUED = {queued}; its range is "
              "judged when it falls due)")
    elif applied:
        print(f"setpoint {what}: applied by the FCS")
    else:
        print(f"setpoint {what}: held by the FCS for its next control step (SP_QUEUED = {queued}; not armed?)")
    return EXIT_OK


def _acm_run(link: GroundLink, acm: Acm, args: argparse.Namespace) -> int:
    # An FCS whose clock runs streams time-stamped telemetry; give it a moment to arrive before deciding the shift
    # (a lockstep FCS that was never armed sends none, and the wait ends after CLOCK_GRACE_S).
    link.wait_until(lambda: link.fcs_time_s > 0.0, timeout_s=CLOCK_GRACE_S)
    offset = timeline_offset(link)
    report = upload_timeline(link, acm, time_offset_s=offset, say=print)
    print(f"{acm.name}: {report.setpoints_queued} setpoints queued, {report.failures} failures scheduled"
          + (f", timeline shifted by {offset:g} s of FCS time" if offset else ""))
    hb = link.fcs_heartbeat
    if hb is None or not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED:
        arm(link)
        print("armed")
    if args.no_wait:
        return EXIT_OK
    end_s = offset + acm.duration_s
    while link.fcs_time_s < end_s - STEP_S:
        sys.stderr.write(f"\r{acm.name}: FCS time {link.fcs_time_s:7.2f} / {end_s:.2f} s")
        sys.stderr.flush()
        link.wait_until(lambda: False, 0.25)
    sys.stderr.write("\n")
    print(f"{acm.name}: done at FCS time {link.fcs_time_s:.2f} s")
    return EXIT_OK


def _fail(link: GroundLink, args: argparse.Namespace) -> int:
    failure_type = FAILURE_TYPES[args.type] if args.fail_command == "inject" else FAILURE_TYPES["ok"]
    factor = args.factor if args.fail_command == "inject" and args.factor is not None else 0.0
    event = FailureEvent(
        t_s=args.at_s, unit=FAILURE_UNITS[args.unit], failure_type=failure_type,
        instance=args.failure_instance, factor=factor, target=1 if args.fcs_only else 0,
    )
    inject_failure(link, event)
    print(f"{command_name(mavlink2.MAV_CMD_INJECT_FAILURE)} {describe_failure(event)}: accepted")
    return EXIT_OK


def _param(link: GroundLink, args: argparse.Namespace) -> int:
    if args.param_command == "list":
        for value in link.param_list():
            print(f"{value.name:<16} {value.value:g}")
        return EXIT_OK
    if args.param_command == "get":
        value = link.param_read(args.name)
        print(f"{value.name} = {value.value:g}")
        return EXIT_OK
    value = link.param_set(args.name, args.value)
    print(f"{value.name} = {value.value:g}: accepted")
    return EXIT_OK


def _record(args: argparse.Namespace) -> int:
    with GroundLink(instance=args.sitl_instance, port=args.port, tlog_path=args.file, key=_key(args)) as link:
        print(f"recording {link.address} to {args.file} (Ctrl-C to stop)")
        start = time.monotonic()
        try:
            while args.duration_s is None or time.monotonic() - start < args.duration_s:
                link.wait_until(lambda: False, 0.2)
        except KeyboardInterrupt:
            pass
        stats = link.stats
    print(f"{args.file}: {stats.tlog_records} records, {stats.packets_received} packets received, "
          f"{stats.lost_packets} lost (sequence gaps), {stats.bad_datagrams} bad datagrams")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
