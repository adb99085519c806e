"""The plant's lockstep loop in this process, for the link and sensor tests: a fake clock, a transport that
answers as the FCS would, and one call that runs the loop against them (nothing sleeps, re-send timing is exact)."""

from __future__ import annotations

import math
import threading

import numpy as np

from sitl.clock import LockstepPacer
from sitl.config import PlantVehicle
from sitl.failure_requests import FailureQueue
from sitl.link import LinkCounters, PlantEndpoint
from sitl.loops import LoopSettings, StepRecorder, run_lockstep
from plumbing.dialect import mavlink2
from sitl.plant import Plant
from sitl.sensors import SensorSuite


class FakeClock:
    """A monotonic clock under test control: sleeping advances it (and is recorded)."""

    def __init__(self) -> None:
        self.t_s = 100.0
        self.sleeps: list[float] = []

    def now_s(self) -> float:
        return self.t_s

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self.t_s:
            self.sleeps.append(deadline_s - self.t_s)
            self.t_s = deadline_s


class ScriptedTransport:
    """An in-process transport: the 'FCS' answers each ODOMETRY inside ``send`` unless silenced; waiting
    advances a fake clock (so re-send timing is exact and nothing sleeps)."""

    peer = ("127.0.0.1", 14560)

    def __init__(self, clock: FakeClock, controls: list[float], rtt_s: float = 0.0) -> None:
        self._fcs = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = mavlink2.MAVLink(None)
        self._clock = clock
        self._controls = controls + [0.0] * (16 - len(controls))
        self.rtt_s = rtt_s
        self.inbox: list[bytes] = []
        self.silent_until_s = -math.inf
        self.odometry_times: list[int] = []
        self.status_times: list[int] = []
        self.resend_clock_s: list[float] = []
        self.datagrams = 0

    def send(self, data: bytes) -> None:
        self.datagrams += 1
        for message in self._fcs.parse_buffer(data) or []:
            if message.get_type() == "ACTUATOR_OUTPUT_STATUS":
                self.status_times.append(message.time_usec)
            elif message.get_type() == "ODOMETRY":
                if self.odometry_times and self.odometry_times[-1] == message.time_usec:
                    self.resend_clock_s.append(self._clock.t_s)
                self.odometry_times.append(message.time_usec)
                if self._clock.t_s >= self.silent_until_s:
                    answer = mavlink2.MAVLink_hil_actuator_controls_message(message.time_usec, self._controls, 128, 1)
                    self.inbox.append(answer.pack(self._fcs))

    def send_command(self, message: object) -> None:
        self.inbox.append(message.pack(self._fcs))  # type: ignore[attr-defined]

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        if not self.inbox:
            return None
        return self.inbox.pop(0), self.peer

    def wait(self, timeout_s: float) -> bool:
        if not self.inbox:
            self._clock.t_s += timeout_s
        else:
            self._clock.t_s += self.rtt_s
        return bool(self.inbox)

    def close(self) -> None:
        self.inbox.clear()


def run_in_process(
    vehicle: PlantVehicle,
    transport: object,
    clock: FakeClock,
    settings: LoopSettings,
    *,
    queue: FailureQueue | None = None,
    counters: LinkCounters | None = None,
    stop: threading.Event | None = None,
    recorder: StepRecorder | None = None,
    sensors: SensorSuite | None = None,
    gps_available: bool = False,
    plant: Plant | None = None,
) -> LinkCounters:
    """Run :func:`sitl.loops.run_lockstep` for ``plant`` (default: a fresh plant of ``vehicle``) against
    ``transport``, paced by ``clock``, until ``settings.duration_s`` or ``stop``; the link's counters.

    ``queue`` and ``counters`` are the endpoint's (made here when not given).
    """
    queue = FailureQueue() if queue is None else queue
    counters = LinkCounters() if counters is None else counters
    endpoint = PlantEndpoint("scripted", np.array(vehicle.u_min), np.array(vehicle.u_max), queue, counters,
                             transport=transport, gps_available=gps_available)
    run_lockstep(Plant(vehicle) if plant is None else plant, endpoint, queue, settings, LockstepPacer(None, clock),
                 clock, threading.Event() if stop is None else stop, recorder, sensors)
    return counters
