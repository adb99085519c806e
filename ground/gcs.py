"""``vtol-gcs`` (also ``python -m ground.gcs``): the ground station's command line.

Subcommands (each takes ``--instance N``: ground link on 127.0.0.1:14550 + 20 N; ``--port P`` overrides it)::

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
    station [--tlog FILE]                    long-lived ground station serving the commands above (ground.station)

While a station runs for the instance, every other command goes through it (:mod:`ground.station_socket`) and
behaves and exits as it does alone; without one, a command holds the link only while it runs and says once that
an FCS in real time then holds position FS_GCS_TIMEOUT_S after its last heartbeat.

Every command waits for its COMMAND_ACK or PARAM_VALUE (setpoints: a SP_QUEUED round trip, which the FCS
answers only after it has processed the setpoint) with a timeout and retries, prints the outcome and exits
non-zero with the reason on failure (exit 1; 2 for bad arguments; 130 when interrupted).

The operations themselves are :mod:`ground.operations` (``vtol-sim`` reuses them); this module keeps the
allocator codes and :func:`check_method`.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

from ground.acm import (
    ACM_DIR,
    Acm,
    AcmError,
    AcmEvent,
    CUSTOM_MODES,
    FAILURE_TYPES,
    FAILURE_UNITS,
    FailureEvent,
    PitchEvent,
    PositionEvent,
    VelocityEvent,
)
from ground.acm_file import factor_problem, load_acm, resolve_acm, velocity_from_polar
from ground.acm_messages import effect_time_ms, pitch_target_message, position_target_message, velocity_target_message
from ground import gcs_options as options
from ground.cli import (
    Parser,
    UsageError,
    parse_args,
)
from ground.limits import first_problem, setpoint_problem
from ground.link import GroundLink
from ground.link_messages import LinkError, command_name
from ground.ports import ground_port
from ground.station import run_station
from ground.station_socket import StationError, connect, forward, socket_path
from ground.operations import (
    FlightWatch,
    _rejection,
    arm,
    describe_failure,
    fcs_limits,
    inject_failure,
    read_queued,
    set_mode,
    state_stale,
    status_snapshot,
    timeline_offset,
    upload_timeline,
)
from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.dialect import mavlink2
from plumbing.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from plumbing.keys import KeyFileError, load_key, private_outputs
from plumbing.methods import METHOD_BY_CODE, METHOD_CODES
from plumbing.param_specs import ParamError, check_set

LOG = logging.getLogger(__name__)
PROG = "vtol-gcs"
CLOCK_GRACE_S = 0.5
"""How long `acm run` waits for time-stamped telemetry before treating the FCS clock as not running (s)."""


def check_method(link: GroundLink, method: str) -> None:
    """Confirm the FCS runs allocator ``method`` (CA_METHOD).

    Raises
    ------
    LinkError
        When CA_METHOD reports another method.
    """
    code = int(round(link.param_read("CA_METHOD").value))
    if code != METHOD_CODES[method]:
        actual = METHOD_BY_CODE[code] if code in METHOD_BY_CODE else str(code)
        raise LinkError(f"the FCS runs allocator {actual} (CA_METHOD = {code}), expected {method}")


# ---------------------------------------------------------------------------------------------- CLI


def _common_options(*, with_instance: bool, top: bool) -> argparse.ArgumentParser:
    """Options every subcommand takes. On the top-level parser they carry the defaults; on the subcommands
    they default to SUPPRESS so that ``vtol-gcs --instance 1 arm`` and ``vtol-gcs arm --instance 1`` agree."""
    common = argparse.ArgumentParser(add_help=False)
    default = (lambda value: value) if top else (lambda value: argparse.SUPPRESS)
    flags = ("--instance", "--sitl-instance") if with_instance else ("--sitl-instance",)
    common.add_argument(*flags, dest="sitl_instance", type=options.instance, default=default(0),
                        help="SITL instance N (ground port 14550 + 20 N)")
    common.add_argument("--port", type=options.port, default=default(None),
                        help="listen on this UDP port instead of the instance's (e.g. behind a MAVProxy --out)")
    common.add_argument("--timeout", type=options.positive, default=default(5.0),
                        help="seconds to wait for the FCS heartbeat")
    common.add_argument("--key", "--key-file", dest="key", type=Path, default=default(None),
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
    status.add_argument("--period", type=options.positive, default=0.5, help="refresh period, s")
    sub.add_parser("arm", parents=[common], help="arm (lockstep: simulation time starts)")
    disarm = sub.add_parser("disarm", parents=[common], help="disarm (refused in flight unless --force)")
    disarm.add_argument("--force", action="store_true",
                        help="force it in flight: the FCS ramps every thrust to 0 at its rate limit, then disarms")
    mode = sub.add_parser("mode", parents=[common], help="switch control mode")
    mode.add_argument("mode", choices=tuple(CUSTOM_MODES))

    setpoint = sub.add_parser("setpoint", parents=[common], help="send a setpoint")
    sp = setpoint.add_subparsers(dest="kind", required=True, parser_class=Parser)
    pos = sp.add_parser("position", parents=[common])
    pos.add_argument("--x-m", type=options.finite, default=None)
    pos.add_argument("--h-m", type=options.finite, default=None)
    pos.add_argument("--rate", type=options.positive, default=None, help="ramp rate, m/s (each given axis)")
    pos.add_argument("--at-s", type=options.effect_time, default=0.0, help="effect time in FCS time (0 = at once)")
    vel = sp.add_parser("velocity", parents=[common])
    vel.add_argument("--v", type=options.finite, default=None, help="airspeed V, m/s (signed)")
    vel.add_argument("--lambda-deg", type=options.flight_path_deg, default=None,
                     help="flight-path angle, deg, in [-90, 90]")
    vel.add_argument("--vx", type=options.finite, default=None, help="inertial NED vx, m/s")
    vel.add_argument("--vz", type=options.finite, default=None, help="inertial NED vz, m/s (down positive)")
    vel.add_argument("--at-s", type=options.effect_time, default=0.0)
    pitch = sp.add_parser("pitch", parents=[common])
    pitch.add_argument("--theta-deg", type=options.finite, required=True)
    pitch.add_argument("--rate-deg-s", type=options.positive, default=None)
    pitch.add_argument("--at-s", type=options.effect_time, default=0.0)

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
            p.add_argument("--factor", type=options.finite, default=None,
                           help="wrong: effectiveness factor in [0, 2]; slow: rate-limit factor in (0, 1] (required for both)")
        p.add_argument("--instance", dest="failure_instance", type=int, required=True,
                       help="1-based thruster number, 0 = all")
        p.add_argument("--at-s", type=options.effect_time, default=0.0,
                       help="effect time in simulation seconds (0 = now)")
        p.add_argument("--fcs-only", action="store_true", help="declare/clear in the FCS only (param6 = 1)")

    param = sub.add_parser("param", parents=[common], help="parameters")
    param_sub = param.add_subparsers(dest="param_command", required=True, parser_class=Parser)
    param_sub.add_parser("list", parents=[common])
    get = param_sub.add_parser("get", parents=[common])
    get.add_argument("name", type=options.param_name)
    pset = param_sub.add_parser("set", parents=[common])
    pset.add_argument("name", type=options.param_name)
    pset.add_argument("value", type=options.param_set_value)

    record = sub.add_parser("record", parents=[common], help="record the ground link to a tlog")
    record.add_argument("file", type=Path)
    record.add_argument("--duration-s", type=options.positive, default=None, help="stop after this many wall seconds")

    station = sub.add_parser("station", parents=[common],
                             help="long-lived ground station: holds the link, serves the other commands")
    station.add_argument("--tlog", type=Path, default=None, help="record the ground link to this tlog")
    station.add_argument("--headless", action="store_true",
                         help="print one line per event instead of the live view (the default when stdin is no terminal)")
    return parser


def _interrupt(signum: int, frame: object) -> None:
    del signum, frame
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``vtol-gcs``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(build_parser(), argv)
    if isinstance(args, int):
        return args
    if threading.current_thread() is not threading.main_thread():
        return _run(args, argv=argv)
    # SIGTERM ends a command as Ctrl-C does: `record` closes its tlog (valid to the last record) and exits 0.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run(args, argv=argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def parse_command(argv: list[str]) -> argparse.Namespace | int:
    """``argv`` parsed, or the exit code of a usage error (reason printed) or ``--help``."""
    return parse_args(build_parser(), argv)


def run_on_link(args: argparse.Namespace, link: GroundLink) -> int:
    """Run a parsed command on ``link`` (a station's) and return its exit code, as the one-shot would."""
    return _run(args, link=link)


def _run(args: argparse.Namespace, *, argv: list[str] | None = None, link: GroundLink | None = None) -> int:
    """Run parsed arguments: through a station serving the ground port when one answers (``argv`` given),
    else on ``link`` (a station running a command it serves), else on a link of its own."""
    try:
        if argv is not None and args.command != "station":
            conn = connect(socket_path(args.port if args.port is not None else ground_port(args.sitl_instance)))
            if conn is not None:
                if args.key is not None:  # the station's key signs the link; a bad --key is still named
                    try:
                        _read_key(args.key)
                    except UsageError:
                        conn.close()
                        raise
                return forward(conn, argv, Path.cwd())
        if args.command == "station":
            return run_station(args, key=_key(args), parse=parse_command, run_command=run_on_link)
        return _dispatch(args, link)
    except (UsageError, AcmError) as exc:  # bad arguments or ACM file: the same code as vtol-sim gives
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (LinkError, StationError, ValueError) as exc:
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
    key = _read_key(args.key)
    private_outputs()  # a signed station's tlog is the owner's only
    return key


def _read_key(path: Path) -> bytes:
    """The key in ``path``; a file that cannot serve as one is a usage error naming it."""
    try:
        return load_key(path)
    except KeyFileError as exc:
        raise UsageError(str(exc)) from None


def _dispatch(args: argparse.Namespace, station_link: GroundLink | None = None) -> int:
    """Validate what can be validated before touching the link, then run the command on ``station_link`` (a
    station's) or on a link of its own (then saying once, on success, how long the FCS keeps on without it)."""
    if args.command == "record":
        return _record(args)
    # Validate everything that can be validated before touching the link.
    acm = load_acm(resolve_acm(args.acm, ACM_DIR)) if args.command == "acm" else None
    setpoint = _setpoint_message(args) if args.command == "setpoint" else None
    # (setpoints and ACMs are checked against the FCS's published limits once the link is up, before sending)
    if args.command == "fail" and args.failure_instance < 0:
        raise UsageError("fail: --instance (the thruster) must be >= 0")
    if args.command == "fail" and args.fail_command == "inject":
        if args.unit == "gps" and args.type not in ("off", "wrong"):
            raise UsageError("fail inject --unit gps: a GPS failure is off or wrong (--factor = north offset in m)")
        if args.type in ("wrong", "slow") and args.factor is None:
            raise UsageError(f"fail inject --type {args.type} needs --factor (the plant has no default for it)")
        if args.type not in ("wrong", "slow") and args.factor is not None:
            raise UsageError(f"fail inject --type {args.type} takes no --factor")
        problem = None if args.factor is None else factor_problem(args.type, args.factor, gps=args.unit == "gps")
        if problem is not None:
            raise UsageError(f"fail inject --type {args.type}: --factor {problem}")
    if args.command == "param" and args.param_command == "set":
        try:  # judged by the FCS's own table (plumbing/param_specs.py); the FCS may be another machine's, with
            # plug-ins of its own: CA_METHOD's code is its to judge
            check_set(args.name, args.value, registered_methods=False)
        except ParamError as exc:
            raise UsageError(f"param set {args.name} {args.value:g}: {exc}: the FCS would refuse it; nothing sent") \
                from None
    if station_link is not None:
        station_link.wait_fcs(args.timeout)
        return _on_link(args, station_link, acm, setpoint)
    with GroundLink(instance=args.sitl_instance, port=args.port, key=_key(args)) as link:
        link.wait_fcs(args.timeout)
        code = _on_link(args, link, acm, setpoint)
        if code == EXIT_OK:
            _say_hold_once(link)
        return code


def _say_hold_once(link: GroundLink) -> None:
    """The one line a command without a station says once it has done its work (a failed one says only why): the
    FCS holds position after the command's last heartbeat."""
    try:
        timeout = f"{link.param_read('FS_GCS_TIMEOUT_S', timeout_s=0.5, retries=1).value:g} s (FS_GCS_TIMEOUT_S)"
    except LinkError:  # the value unread (e.g. an unsigned command to a signed FCS): its name alone
        timeout = "FS_GCS_TIMEOUT_S (its value unread)"
    print(f"note: no vtol-gcs station for {link.address}: an FCS in real time holds position {timeout} "
          "after this command's last heartbeat; `vtol-gcs station` keeps the link", file=sys.stderr)


DISARM_REFUSED = ("disarm refused: armed in flight (the FCS answered MAV_RESULT_DENIED); `vtol-gcs disarm --force` forces it "
                  "(the FCS then ramps every thrust to 0 at its rate limit and disarms)")


def _disarm(link: GroundLink) -> None:
    """A plain disarm; the FCS's refusal in flight named with vtol-gcs's own option, ``--force``."""
    ack = link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))
    if ack.result == mavlink2.MAV_RESULT_DENIED:
        raise LinkError(DISARM_REFUSED)
    link.require_accepted(ack, "disarm")


def _on_link(args: argparse.Namespace, link: GroundLink, acm: Acm | None, setpoint: tuple | None) -> int:
    if args.command == "status":
        return _status(link, args)
    if args.command == "disarm" and not args.force:
        _disarm(link)
        print("disarm: accepted")
        return EXIT_OK
    if args.command in ("arm", "disarm"):
        arm(link, args.command == "arm", force=args.command == "disarm" and args.force)
        print(f"{args.command}: accepted")
        return EXIT_OK
    if args.command == "mode":
        mark = len(link.statustexts())
        set_mode(link, CUSTOM_MODES[args.mode])
        print(f"mode {args.mode}: accepted")
        _say_superseded(link.statustexts()[mark:])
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
    _say_superseded(link.statustexts()[mark:])
    if rejected:
        print(f"error: setpoint {what} rejected by the FCS: {rejected}", file=sys.stderr)
        return EXIT_FAILED
    hb = link.fcs_heartbeat
    disarmed = hb is not None and not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    if ms > 0 and args.at_s <= (now_s := link.fcs_time_s):  # past due when it arrived
        when = "at the arm (only the last per channel and mode count then)" if disarmed else "at its next control step"
        print(f"setpoint {what}: t = {args.at_s:g} s is already past (FCS time {now_s:.2f} s): the FCS applies it "
              f"{when} (SP_QUEUED = {queued}; its range is judged then)")
    elif ms > 0:
        print(f"setpoint {what}: queued by the FCS for t = {args.at_s:g} s (SP_QUEUED = {queued}; its range is "
              "judged when it falls due)")
    elif applied:
        print(f"setpoint {what}: applied by the FCS")
    else:
        if disarmed:
            print(f"setpoint {what}: held by the FCS until it is armed (SP_QUEUED = {queued}; only the last per "
                  "channel and the last mode count at arm)")
        else:
            print(f"setpoint {what}: held by the FCS for its next control step (SP_QUEUED = {queued})")
    return EXIT_OK


def _say_superseded(texts: list) -> None:
    """The FCS's word that a setpoint or mode sent while disarmed supersedes an earlier one (only the last per
    channel and the last mode count at arm)."""
    for text in texts:
        if " supersedes " in text.text:
            print(f"FCS: {text.text}")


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
    watch = FlightWatch(args.timeout, time.monotonic())
    while link.fcs_time_s < end_s - CONTROL_PERIOD_S:
        sys.stderr.write(f"\r{acm.name}: FCS time {link.fcs_time_s:7.2f} / {end_s:.2f} s")
        sys.stderr.flush()
        link.wait_until(lambda: False, 0.25)
        lost = watch.check(time.monotonic(), link.fcs_silent_s, link.fcs_time_s, state_stale(link))
        if lost is not None:
            sys.stderr.write("\n")
            print(f"error: {acm.name}: {lost}", file=sys.stderr)
            return EXIT_FAILED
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


def _param_text(name: str, value: float) -> str:
    """A parameter's value as printed: an integer in full (a plug-in's CA_METHOD code has 7 digits, which ``:g``
    rounds), anything else as ``:g``; CA_METHOD with the allocator it names."""
    text = str(int(value)) if value.is_integer() and abs(value) < 2 ** 53 else f"{value:g}"
    if name == "CA_METHOD":
        text += f" ({METHOD_BY_CODE.get(int(value), 'no registered allocator here')})" if value.is_integer() else ""
    return text


def _param(link: GroundLink, args: argparse.Namespace) -> int:
    if args.param_command == "list":
        for value in link.param_list():
            print(f"{value.name:<16} {_param_text(value.name, value.value)}")
        return EXIT_OK
    if args.param_command == "get":
        value = link.param_read(args.name)
        print(f"{value.name} = {_param_text(value.name, value.value)}")
        return EXIT_OK
    value = link.param_set(args.name, args.value)
    print(f"{value.name} = {_param_text(value.name, value.value)}: accepted")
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
        if link.fcs_heartbeat is not None:
            _say_hold_once(link)
        stats = link.stats
    print(f"{args.file}: {stats.tlog_records} records, {stats.packets_received} packets received, "
          f"{stats.lost_packets} lost (sequence gaps), {stats.bad_datagrams} bad datagrams")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
