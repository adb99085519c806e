"""A scripted fake FCS for the ground-station tests (imported by test_link.py and test_gcs.py), and its self-tests.

It behaves like the FCS's ground link (docs/architecture.md §5) as far as the ground station can see: it sends to
the ground port from an ephemeral port (``udpout``), heartbeats, answers PARAM_* and COMMAND_LONG (a SYS_STATUS
before the ACK of MAV_CMD_REQUEST_MESSAGE 1), queues timed setpoints (SP_QUEUED), and can stream telemetry.
Scripted misbehaviour: drop the first N setpoints, drop the first N COMMAND_ACKs, answer a command with a chosen
result, refuse a PARAM_SET, reject setpoints with a STATUSTEXT, skip sequence numbers, send garbage, report no
plant on the simulation link for the first N SYS_STATUS requests.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

from plumbing.dialect import mavlink2

LIMITS = {"LIM_ALT_MIN_M": -1000.0, "LIM_ALT_MAX_M": 3000.0, "LIM_PITCH_DEG": 10.0, "LIM_V_MIN": -5.0,
          "LIM_V_MAX": 80.0, "LIM_FPA_MIN_DEG": -2.0, "LIM_FPA_MAX_DEG": 4.0}  # configs/fcs.toml's, as the FCS's
PARAMS = ("CA_METHOD", "CA_IMAX", "CA_GAMMA", "SP_QUEUED", "FS_GCS_TIMEOUT_S", *LIMITS)
READ_ONLY = ("SP_QUEUED", *LIMITS)


@dataclass
class Script:
    """What the fake does."""

    method_code: float = 2.0
    drop_setpoints: int = 0
    drop_acks: int = 0
    results: dict[int, int] = field(default_factory=dict)    # command -> MAV_RESULT
    refuse_params: frozenset[str] = frozenset()
    reject_setpoints: bool = False
    heartbeat_period_s: float = 0.05
    initial_queued: int = 0
    hold_immediate: bool = False   # queue at-once setpoints for the next control step (a lockstep FCS not armed)
    plant_after_requests: int | None = 0  # SYS_STATUS requests answered "no plant" before it is heard (None: all)
    arm_rejections: int = 0  # arms answered TEMPORARILY_REJECTED first (the FCS has not heard the plant yet)


class FakeFcs:
    """Thread-based fake FCS on 127.0.0.1 talking to a ground port."""

    def __init__(self, ground_port: int, script: Script | None = None) -> None:
        self.ground = ("127.0.0.1", ground_port)
        self.script = script or Script()
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.params = {"CA_METHOD": self.script.method_code, "CA_IMAX": 10.0, "CA_GAMMA": 1.0e6,
                       "SP_QUEUED": float(self.script.initial_queued), "FS_GCS_TIMEOUT_S": 5.0, **LIMITS}
        self.queued: list[object] = []
        self.applied: list[object] = []
        self.commands: list[object] = []
        self.received: list[object] = []
        self.armed = False
        self.mode = 0
        self.status_requests = 0  # MAV_CMD_REQUEST_MESSAGE(SYS_STATUS) answered
        self.streaming = False   # True: one step of telemetry per receive poll (about 50 Hz)
        self._k = 0
        self._drop_setpoints = self.script.drop_setpoints
        self._drop_acks = self.script.drop_acks
        self._arm_rejections = self.script.arm_rejections
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._lock = threading.Lock()

    def __enter__(self) -> "FakeFcs":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()

    # -------------------------------------------------------------- sending
    def send(self, msg: object, *, skip_seq: int = 0) -> None:
        with self._lock:
            self.mav.seq = (self.mav.seq + skip_seq) % 256
            data = bytes(msg.pack(self.mav))
            self.mav.seq = (self.mav.seq + 1) % 256
            try:
                self.sock.sendto(data, self.ground)
            except OSError:
                pass

    def send_together(self, *messages: object) -> None:
        """Several messages in one datagram, in order (as the FCS sends a requested message and its ACK)."""
        with self._lock:
            data = b""
            for msg in messages:
                data += bytes(msg.pack(self.mav))
                self.mav.seq = (self.mav.seq + 1) % 256
            try:
                self.sock.sendto(data, self.ground)
            except OSError:
                pass

    def sys_status(self) -> object:
        """SYS_STATUS as the FCS fills it: every bit healthy, the motor outputs once the plant is heard."""
        heard = self.script.plant_after_requests is not None and self.status_requests > self.script.plant_after_requests
        health = 0xFFFFFFFF & ~(0 if heard else mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
        return mavlink2.MAVLink_sys_status_message(0x20FC00, 0x200000, health, 0, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.ground)

    def heartbeat(self) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_VTOL_TILTROTOR, mavlink2.MAV_AUTOPILOT_GENERIC,
                                                     base, self.mode, mavlink2.MAV_STATE_ACTIVE, 3))

    def telemetry(self, k: int, *, skip_seq: int = 0) -> None:
        """One control step's telemetry (time k * 10 ms), plausible values, in one datagram as the FCS sends a step's
        (a reader that has the step's first message has all of it); ``skip_seq`` sequence numbers skipped before it."""
        usec, ms = k * 10_000, k * 10
        with self._lock:
            self.mav.seq = (self.mav.seq + skip_seq) % 256
        self.send_together(
            mavlink2.MAVLink_actuator_output_status_message(usec, 4, [4.9, 4.9, 1.5708, 1.5708] + [0.0] * 28),
            mavlink2.MAVLink_debug_vect_message(b"TAU_C", usec, 0.0, -9.81, 0.0),
            mavlink2.MAVLink_debug_vect_message(b"TAU_A", usec, 0.0, -9.8, 0.0),
            mavlink2.MAVLink_named_value_int_message(ms, b"CA_ITER", 2),
            mavlink2.MAVLink_named_value_int_message(ms, b"CA_WSET", 0b01),
            mavlink2.MAVLink_named_value_int_message(ms, b"CA_WRATE", 0b01),
            mavlink2.MAVLink_named_value_int_message(ms, b"FAULTS", (1 << 2) | (1 << 17)),
            mavlink2.MAVLink_attitude_message(ms, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0),
            mavlink2.MAVLink_local_position_ned_message(ms, 1.5, 0.0, -1000.0, 0.2, 0.0, -0.1),
            mavlink2.MAVLink_position_target_local_ned_message(ms, 1, 0, 0.0, 0.0, -1050.0, 0.0, 0.0, -4.0,
                                                               0, 0, 0, 0, 0),
            mavlink2.MAVLink_attitude_target_message(ms, 0, [1.0, 0.0, 0.0, 0.0], 0, 0.007, 0, 0))

    # -------------------------------------------------------------- receiving
    def _loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self.script.heartbeat_period_s
                self.heartbeat()
            if self.streaming:
                self.telemetry(self._k)
                self._k += 1
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            try:
                msg = self.rx.decode(bytearray(data))
            except Exception:  # noqa: BLE001
                continue
            self.received.append(msg)
            self._dispatch(msg)

    def _dispatch(self, msg: object) -> None:
        kind = msg.get_type()
        if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            if self._drop_setpoints > 0:
                self._drop_setpoints -= 1
                return
            if self.script.reject_setpoints:
                self.send(mavlink2.MAVLink_statustext_message(4, b"setpoint rejected: altitude out of range"))
                return
            if msg.time_boot_ms > 0 or self.script.hold_immediate:
                self.queued.append(msg)
                self.params["SP_QUEUED"] = float(len(self.queued) + self.script.initial_queued)
            else:
                self.applied.append(msg)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index >= 0:
                name = PARAMS[msg.param_index]
            if name in self.params:
                self._param_value(name)
            else:  # as the FCS: a STATUSTEXT (in 50-character chunks), no PARAM_VALUE
                text = f"PARAM_REQUEST_READ refused: unknown parameter {name!r}".encode()
                for seq, start in enumerate(range(0, len(text) + 1, 50)):
                    self.send(mavlink2.MAVLink_statustext_message(4, text[start:start + 50], 7, seq))
        elif kind == "PARAM_REQUEST_LIST":
            for name in PARAMS:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.script.refuse_params or name in READ_ONLY:
                self.send(mavlink2.MAVLink_statustext_message(4, f"PARAM_SET {name} refused: read-only".encode()))
            elif name in self.params:
                self.params[name] = msg.param_value
            if name in self.params:
                self._param_value(name)
        elif kind == "COMMAND_LONG":
            self.commands.append(msg)
            if self._drop_acks > 0:
                self._drop_acks -= 1
                return
            results = self.script.results
            result = results[msg.command] if msg.command in results else mavlink2.MAV_RESULT_ACCEPTED
            if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0 and self._arm_rejections:
                self._arm_rejections -= 1
                result = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            if (msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 0.0 and self.armed
                    and msg.param2 != 21196.0):  # as the FCS: no disarm in flight unless forced
                self.send(mavlink2.MAVLink_statustext_message(4, b"disarm refused: armed in flight"))
                result = mavlink2.MAV_RESULT_DENIED
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                if msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = msg.param1 == 1.0
                elif msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                    self.mode = int(msg.param2)
            ack = mavlink2.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190)
            if (result == mavlink2.MAV_RESULT_ACCEPTED and msg.command == mavlink2.MAV_CMD_REQUEST_MESSAGE
                    and msg.param1 == mavlink2.MAVLINK_MSG_ID_SYS_STATUS):
                self.status_requests += 1
                self.send_together(self.sys_status(), ack)
                return
            self.send(ack)

    def _param_value(self, name: str) -> None:
        self.send(mavlink2.MAVLink_param_value_message(name.encode(), self.params[name],
                                                       mavlink2.MAV_PARAM_TYPE_REAL32, len(PARAMS),
                                                       PARAMS.index(name)))


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_for(condition: object, timeout_s: float = 5.0) -> bool:
    """Poll ``condition()`` until true or the timeout (no fixed sleeps in the tests)."""
    deadline = time.monotonic() + timeout_s
    event = threading.Event()
    while time.monotonic() < deadline:
        if condition():
            return True
        event.wait(0.005)
    return bool(condition())


def test_fake_answers_a_raw_param_request() -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground:
        ground.bind(("127.0.0.1", port))
        ground.settimeout(2.0)
        with FakeFcs(port) as fake:
            data, addr = ground.recvfrom(65535)  # its heartbeat tells us where it is
            rx = mavlink2.MAVLink(None)
            assert rx.decode(bytearray(data)).get_type() == "HEARTBEAT"
            gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            ground.sendto(bytes(mavlink2.MAVLink_param_request_read_message(1, 1, b"CA_METHOD", -1).pack(gcs)), addr)
            assert wait_for(lambda: any(m.get_type() == "PARAM_REQUEST_READ" for m in fake.received))
