"""The FCS's two links and the one dispatch place per link.

Simulation link (``udpin:127.0.0.1:14560 + 20 N``): the plant sends ``ACTUATOR_OUTPUT_STATUS`` and
``ODOMETRY`` for each step (with sensors: ``HIL_GPS`` when a fix is due and ``HIL_SENSOR`` last, decoded by
:mod:`fcs.mavlink.sensor_messages`), one datagram; the FCS answers ``HIL_ACTUATOR_CONTROLS`` and forwards
MAV_CMD_INJECT_FAILURE, one datagram. Ground link (``udpout:127.0.0.1:14550 + 20 N``): each step's telemetry in
one datagram out; parameters, setpoints and commands in.

Each endpoint is a :class:`fcs.mavlink.endpoint.MavSocket` (pinned peer, signing); every accepted message then goes
through :meth:`FcsLinks.dispatch_sim` or :meth:`FcsLinks.dispatch_ground`, the single place per link where inbound
traffic is judged. The loops that drive the links are :mod:`fcs.mavlink.runtime`.

Ground link lost (no HEARTBEAT from a ground station for FS_GCS_TIMEOUT_S of the monotonic clock, after one was
heard): GROUND_LINK_LOST, and in real time the position-hold failsafe (:mod:`fcs.failsafe`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from fcs.app import CommandLong, FlightControlApp, StepOutput
from fcs.step.state_source import PlantState, SensorState
from fcs.faults import Severity
from plumbing.dialect import mavlink2
from fcs.mavlink.decoding import addressed_to_fcs, decode_attitude_target, decode_odometry, decode_position_target
from fcs.mavlink.endpoint import MAX_FRAMES_PER_POLL, PLANT_COMPID, MavSocket
from fcs.mavlink.heartbeat import FCS_SYSID
from fcs.mavlink.sensor_messages import decode_hil_gps, decode_hil_sensor
from fcs.mavlink.services import requested_message
from fcs.mavlink.telemetry import CommandAck, Outgoing, StatusText, TelemetryEncoder
from fcs.params import param_id_text
from fcs.setpoints import SetpointError
from plumbing.wrong_key import WrongKeyWatch

__all__ = ["FcsLinks", "LinkCounters"]

LOGGER = logging.getLogger(__name__)

REJECT_REPORT_S = 5.0  # wall seconds between two STATUSTEXTs about refused traffic
WALL_HEARTBEAT_S = 1.0


@dataclass
class LinkCounters:
    """What happened on the links (reported at exit)."""

    states: int = 0
    gated_states: int = 0
    answers: int = 0
    duplicates: int = 0
    unexpected_sim: int = 0
    unexpected_ground: int = 0
    refused_states: int = 0
    ignored_not_for_us: int = 0
    time_jumps: int = 0
    resyncs: int = 0  # real time: a jump confirmed by the next state, taken (fcs.mavlink.runtime.NewestState)

    def summary(self) -> str:
        """One line."""
        return (f"states={self.states} gated={self.gated_states} answers={self.answers} "
                f"duplicates={self.duplicates} refused_states={self.refused_states} time_jumps={self.time_jumps} "
                f"resyncs={self.resyncs} "
                f"unexpected sim={self.unexpected_sim} ground={self.unexpected_ground} "
                f"not_for_us={self.ignored_not_for_us}")


class FcsLinks:
    """Both endpoints, the encoder and the dispatch of each link.

    Parameters
    ----------
    app
        The flight-control app.
    sim, gcs
        Simulation and ground endpoints.
    wall
        Wall-clock source (seconds) for the ground-link watchdog and the idle heartbeat only.
    """

    def __init__(self, app: FlightControlApp, sim: MavSocket, gcs: MavSocket,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.app = app
        self.sim = sim
        self.gcs = gcs
        self._wall = wall
        self.counters = LinkCounters()
        self.encoder = TelemetryEncoder(app.vehicle.u_min, app.vehicle.u_max,
                                        has_sensors=app.control.estimator_kind == "ekf")
        self.sim_encoder = TelemetryEncoder(app.vehicle.u_min, app.vehicle.u_max)
        self._reported_rejections = 0
        self._last_rejection_report_wall = -math.inf
        self._actuator: tuple[int, np.ndarray] | None = None
        self._gps_fixes: list[Any] = []  # HIL_GPS fixes waiting for their step's HIL_SENSOR
        self._m = 2 * app.vehicle.n_thrusters
        self._last_heartbeat_wall = -math.inf
        self._wrong_key_sim = WrongKeyWatch("frames from the plant")
        self._wrong_key_ground = WrongKeyWatch("frames from the ground")
        self.on_state: Callable[[PlantState | SensorState], None] = lambda state: None
        self.load_permille = 0
        self._plant_reason = ""  # the plant's STATUSTEXT that comes with a refusal, until its COMMAND_ACK

    # ------------------------------------------------------------------ simulation link

    def dispatch_sim(self, msg: Any) -> None:
        """Judge one message from the plant: the single entry point of the simulation link."""
        kind = msg.get_type()
        if kind == "ACTUATOR_OUTPUT_STATUS":
            if msg.active != self._m:
                self.counters.unexpected_sim += 1
                LOGGER.debug("ACTUATOR_OUTPUT_STATUS with %d actuators (expected %d) dropped", msg.active, self._m)
                return
            self._actuator = (int(msg.time_usec), np.array(msg.actuator[: self._m], dtype=float))
        elif kind == "ODOMETRY":
            try:
                state = decode_odometry(msg, self._actuator)
            except ValueError as exc:
                self.counters.refused_states += 1
                LOGGER.debug("ODOMETRY refused: %s", exc)
                return
            self.counters.states += 1
            self.on_state(state)
        elif kind in ("HIL_GPS", "HIL_SENSOR"):
            self._dispatch_sensor(msg)
        elif kind == "COMMAND_ACK":  # the plant's verdict on a forwarded injection, its reason just before
            LOGGER.info("plant answered command %d: result %d", msg.command, msg.result)
            reason, self._plant_reason = self._plant_reason, ""
            self.send_ground(self.app.plant_verdict(int(msg.command), int(msg.result), reason))
        elif kind == "STATUSTEXT":
            self._plant_reason = str(msg.text)[:50]
        elif kind == "HEARTBEAT":
            return
        else:
            self.counters.unexpected_sim += 1
            LOGGER.debug("unexpected %s on the simulation link dropped", kind)

    def _dispatch_sensor(self, msg: Any) -> None:
        """HIL_GPS waits for its step; HIL_SENSOR completes the step (with the fixes that came before it)."""
        try:
            if msg.get_type() == "HIL_GPS":
                self._gps_fixes.append(decode_hil_gps(msg))
                return
            state = decode_hil_sensor(msg, tuple(self._gps_fixes), self._actuator)
        except ValueError as exc:
            self.counters.refused_states += 1
            LOGGER.debug("%s refused: %s", msg.get_type(), exc)
            return
        self._gps_fixes.clear()
        self.counters.states += 1
        self.on_state(state)

    def send_answer(self, out: StepOutput) -> None:
        """HIL_ACTUATOR_CONTROLS for a step and anything to forward to the plant, in one datagram (encoded
        and signed afresh each time, a re-sent answer too)."""
        answer = self.sim_encoder.actuator_controls(out.record.state_time_usec, out.command_u, out.armed)
        self.sim.send_all([answer] + self._plant_commands())
        self.counters.answers += 1

    def flush_plant(self) -> None:
        """Forward pending commands (MAV_CMD_INJECT_FAILURE) to the plant."""
        self.sim.send_all(self._plant_commands())

    def _plant_commands(self) -> list[Outgoing]:
        return [self.sim_encoder.plant_command(c, FCS_SYSID, PLANT_COMPID) for c in self.app.drain_plant_commands()]

    # ------------------------------------------------------------------ ground link

    def dispatch_ground(self, msg: Any) -> None:
        """Judge one message from a ground station: the single entry point of the ground link."""
        kind = msg.get_type()
        app = self.app
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS:
                app.ground_heartbeat(self._wall())
            return
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                self.send_ground(app.param_list())
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                self.send_ground(app.param_read(param_id_text(msg.param_id), int(msg.param_index)))
        elif kind == "PARAM_SET":
            if self._for_us(msg):
                self.send_ground(app.param_set(param_id_text(msg.param_id), float(msg.param_value)))
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            if not self._for_us(msg):
                return
            decode = decode_position_target if kind == "SET_POSITION_TARGET_LOCAL_NED" else decode_attitude_target
            try:
                effect_s, setpoint = decode(msg)
            except SetpointError as exc:
                self.send_ground(app.reject_setpoint(f"{kind} refused: {exc}"))
                return
            self.send_ground(app.submit(effect_s, setpoint))
        elif kind == "FILE_TRANSFER_PROTOCOL":  # no file server: a NAK, so the ground falls back to PARAM_* at once
            if addressed_to_fcs(int(msg.target_system), int(msg.target_component)):
                self.gcs.send(self.encoder.ftp_nak(msg.payload, msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "COMMAND_LONG" and (wanted := requested_message(int(msg.command), float(msg.param1))) is not None:
            if self._for_us(msg):  # the message, then its ACCEPTED, in one datagram
                reply = (self.encoder.autopilot_version() if wanted == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                         else self.sys_status())
                ack = CommandAck(int(msg.command), 0, msg.get_srcSystem(), msg.get_srcComponent())
                self.gcs.send_all([reply] + self._ground_messages([ack]))
        elif kind == "COMMAND_LONG":
            if not self._for_us(msg):
                return
            command = CommandLong(int(msg.command), (float(msg.param1), float(msg.param2), float(msg.param3),
                                                     float(msg.param4), float(msg.param5), float(msg.param6),
                                                     float(msg.param7)), msg.get_srcSystem(), msg.get_srcComponent())
            self.send_ground(app.command(command, plant_reachable=self.sim.has_peer))
            self.flush_plant()
        else:
            self.counters.unexpected_ground += 1
            LOGGER.debug("unexpected %s on the ground link dropped", kind)

    def _for_us(self, msg: Any) -> bool:
        if addressed_to_fcs(int(msg.target_system), int(msg.target_component)):
            return True
        self.counters.ignored_not_for_us += 1
        return False

    def send_ground(self, messages: list[Any]) -> None:
        """Encode and send ground messages (records from the app), packed into one datagram."""
        self.gcs.send_all(self._ground_messages(messages))

    def _ground_messages(self, records: list[Any]) -> list[Outgoing]:
        return [msg for record in records for msg in self.encoder.ground_message(record)]

    def sys_status(self) -> Outgoing:
        """SYS_STATUS now (MAV_CMD_REQUEST_MESSAGE; the motor outputs healthy once a plant has been heard)."""
        return self.encoder.sys_status(armed=self.app.armed, faults=self.app.faults.bits,
                                       load_permille=self.load_permille,
                                       errors_comm=self.sim.bad_packets + self.gcs.bad_packets,
                                       drop_rate_comm=self.sim.drop_rate_comm(), plant_reachable=self.sim.has_peer)

    def send_step_telemetry(self, out: StepOutput) -> None:
        """The streams due for one step and the step's STATUSTEXTs: one datagram."""
        errors = self.sim.bad_packets + self.gcs.bad_packets
        messages = self.encoder.step(out.record, self.app.rates, self.load_permille, errors,
                                     self.sim.drop_rate_comm(), plant_reachable=self.sim.has_peer)
        if messages and messages[0][0] is mavlink2.MAVLink_heartbeat_message:
            self._last_heartbeat_wall = self._wall()
        self.gcs.send_all(messages + self._ground_messages(self.app.drain_ground_messages()))

    def rejected(self) -> int:
        """Everything refused on both links: foreign, unsigned, badly signed, replayed, time jumps."""
        return self.sim.rejected + self.gcs.rejected + self.counters.time_jumps

    def report(self) -> dict[str, Any]:
        """Counters of both links by name (exit summary, ``--stats``)."""
        return {"sim_link": {**self.sim.report(), "states": self.counters.states,
                             "duplicates": self.counters.duplicates, "time_jumps": self.counters.time_jumps,
                             "resyncs": self.counters.resyncs,
                             "refused_states": self.counters.refused_states, "answers": self.counters.answers,
                             "drop_rate_comm": self.sim.drop_rate_comm()},
                "ground_link": {**self.gcs.report(), "not_for_us": self.counters.ignored_not_for_us},
                "rejected": self.rejected()}

    def _report_rejections(self, now: float) -> None:
        """A STATUSTEXT when something was refused since the last one, at most every REJECT_REPORT_S."""
        total = self.rejected()
        if total == self._reported_rejections or now - self._last_rejection_report_wall < REJECT_REPORT_S:
            return
        self._reported_rejections = total
        self._last_rejection_report_wall = now
        sim, gcs = self.sim.codec.rx, self.gcs.codec.rx
        text = (f"LINK rejected: sim foreign {self.sim.foreign} unsigned {sim.unsigned} badsig {sim.bad_signature} "
                f"replay {sim.replayed} jumps {self.counters.time_jumps}; ground foreign {self.gcs.foreign} "
                f"unsigned {gcs.unsigned} badsig {gcs.bad_signature} replay {gcs.replayed}")
        LOGGER.warning("%s", text)
        self.gcs.send_all(self.encoder.status_text(StatusText(int(Severity.WARNING), text)))

    def _say_wrong_key(self) -> None:
        """Badly signed frames from a peer never heard: one line at once (:mod:`plumbing.wrong_key`)."""
        for watch, endpoint, heard in ((self._wrong_key_sim, self.sim, self.sim.has_peer),
                                       (self._wrong_key_ground, self.gcs, self.app.gcs_watchdog.heard)):
            text = watch.check(endpoint.codec.rx.bad_signature, heard)
            if text is not None:
                LOGGER.error("%s", text)
                self.send_ground([StatusText(int(Severity.ERROR), text)])

    def housekeeping(self) -> None:
        """Wall-time duties: heartbeat while no steps run (lockstep before arming), ground-link watchdog."""
        now = self._wall()
        if now - self._last_heartbeat_wall >= WALL_HEARTBEAT_S:
            self.gcs.send(self.encoder.heartbeat(int(self.app.mode), self.app.armed))
            self._last_heartbeat_wall = now
        self.app.watch_ground_link(now)
        self._say_wrong_key()
        self._report_rejections(now)
        self.send_ground(self.app.drain_ground_messages())

    def poll(self, endpoint: MavSocket, budget: int = MAX_FRAMES_PER_POLL) -> None:
        """Dispatch what has arrived on ``endpoint``, at most ``budget`` messages (the rest waits)."""
        dispatch = self.dispatch_sim if endpoint is self.sim else self.dispatch_ground
        for msg in endpoint.receive(budget):
            dispatch(msg)
