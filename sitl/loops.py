"""The plant's lockstep and real-time loops on the simulation link: they drive any object with the
:class:`PlantLike` interface through the endpoint (:mod:`sitl.link`), one control period per step; a lockstep
state is re-sent after :class:`ResendTimer`'s timeout."""

from __future__ import annotations

import logging
import math
import threading
import collections
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sitl.clock import Clock, LockstepPacer, RealTimeTicker
from sitl.failure_requests import FailureQueue
from sitl.link import ActuatorAnswer, LinkCounters, PlantEndpoint, STEP_S, STEP_USEC, denormalise_controls
from sitl.sensors import SensorFrame, SensorSuite
from plumbing.step_trace import StepTrace

LOGGER = logging.getLogger(__name__)

DEFAULT_RESEND_TIMEOUT_S = 0.2   # the longest wait before a re-send (backing off from a slow or absent FCS)
DEFAULT_RESEND_MIN_S = 0.001     # the shortest: a loopback round trip is well below it
INITIAL_RESEND_S = 0.02          # before the first round trip has been measured
TRACE_POINTS = ("state ready", "state sent", "answer in", "re-sent")  # lockstep (plumbing/step_trace.py)
STATE_READY, STATE_SENT, ANSWER_IN, RESENT = range(len(TRACE_POINTS))
WAIT_SLICE_S = 0.05  # longest single wait on the socket, so a stop request is seen promptly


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

    def step(self, u_cmd: np.ndarray, dt_s: float = STEP_S) -> None: ...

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

    def timeout_s(self, attempt: int, waiting_for_arm: bool = False) -> float:
        """How long to wait after the ``attempt``-th send of a state (0 = the first). ``waiting_for_arm``: no answer
        has come yet (the FCS answers once armed), so the silence is not a slow FCS: no back-off, the state is
        re-sent every RTO, and an FCS that starts after the plant hears it that soon (docs/decisions/wire.md
        WIR-26)."""
        return min(self.rto_s * (1 << min(0 if waiting_for_arm else attempt, 16)), self.max_s)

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


TruthRow = tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _integrate(
    plant: PlantLike,
    u_cmd: np.ndarray,
    time_usec: int,
    state: np.ndarray,
    actuator_position: np.ndarray,
) -> TruthRow:
    """One 10 ms step; its truth-log row (:meth:`StepRecorder.append`'s arguments, copies): the state as sent,
    the command as the plant applied it and the failures in force during the step."""
    failure_code = plant.failure_code
    physical = plant.actuator_physical
    plant.step(u_cmd, STEP_S)
    return time_usec * 1e-6, state, actuator_position, plant.actuator_command, failure_code, physical


def _record(recorder: StepRecorder | None, row: TruthRow | None) -> None:
    if row is not None and recorder is not None:
        recorder.append(*row)


def run_lockstep(plant: PlantLike, endpoint: PlantEndpoint, queue: FailureQueue, settings: LoopSettings,
                 pacer: LockstepPacer, clock: Clock, stop: threading.Event, recorder: StepRecorder | None = None,
                 sensors: SensorSuite | None = None) -> LinkCounters:
    """Lockstep: the plant owns time; step k is integrated only after the answer carrying its time_usec.

    Each step k: apply failures due at t_k; send the state of step k; wait for the answer, re-sending the
    same state after the :class:`ResendTimer`'s timeout (a few ms on loopback, backing off up to
    ``resend_timeout_s``; the first state, until the arm's answer, every initial timeout); apply failures that
    arrived meanwhile with an effect time <= t_k (NaN or past: at once); integrate one 10 ms step with the command
    held. Simulation time starts with the first answer (the FCS answers only once armed). Ends after
    ``duration_s`` of simulated time or when ``stop`` is set (between steps or while waiting). Step k's truth-log
    row is written right after the state of step k + 1 has been sent (while the FCS computes; at the end for the
    last step).
    """
    counters = endpoint.counters
    total_steps = settings.total_steps
    held_u = settings.initial_u.copy()
    timer = ResendTimer(settings.resend_min_s, settings.resend_timeout_s)
    started_s = clock.now_s()
    step = 0
    row: TruthRow | None = None  # the last step's truth-log row, written once the next state is on its way
    trace = StepTrace.from_environment("plant", TRACE_POINTS)
    while not stop.is_set() and (total_steps is None or step < total_steps):
        time_usec = step * STEP_USEC
        _apply_due(plant, queue, time_usec, counters, sensors)
        pacer.wait_for_step(step)
        state = np.array(plant.state, dtype=float)
        actuator_position = np.array(plant.actuator_position, dtype=float)
        endpoint.expected_time_usec = time_usec
        endpoint.answer = None
        if trace is not None:
            trace.mark(STATE_READY)
        endpoint.send_state(time_usec, state, actuator_position, _frame(sensors, step, plant, state))
        if trace is not None:
            trace.mark(STATE_SENT)
        sent_s = clock.now_s()
        _record(recorder, row)  # while the FCS computes (docs/decisions/timing.md TIM-5)
        row = None
        attempt = 0
        deadline_s = sent_s + timer.timeout_s(attempt)
        # no poll(0.0) first: the first wait returns at once when something is there, and dispatches the same
        while endpoint.answer is None and not stop.is_set():
            now_s = clock.now_s()
            if now_s >= deadline_s:
                endpoint.resend_state()
                if trace is not None:
                    trace.mark(RESENT)
                attempt += 1
                deadline_s = now_s + timer.timeout_s(attempt, waiting_for_arm=step == 0)
                continue
            endpoint.poll(min(deadline_s - now_s, WAIT_SLICE_S))
        if trace is not None:
            trace.mark(ANSWER_IN)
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
        row = _integrate(plant, u_cmd, time_usec, state, actuator_position)
        held_u = u_cmd
        step += 1
        counters.steps = step
    _record(recorder, row)
    if trace is not None:
        trace.write()
    if step > 0:
        counters.run_wall_us = int(round((clock.now_s() - started_s) * 1e6))
    endpoint.expected_time_usec = None
    endpoint.sync_counters()
    return counters


def run_realtime(plant: PlantLike, endpoint: PlantEndpoint, queue: FailureQueue, settings: LoopSettings,
                 ticker: RealTimeTicker, stop: threading.Event, recorder: StepRecorder | None = None,
                 sensors: SensorSuite | None = None) -> LinkCounters:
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
        row = _integrate(plant, held_u, time_usec, state, actuator_position)
        if recorder is not None:
            recorder.append(*row)
        step += 1
        counters.steps = step
        ticker.wait_for_tick(step)
        counters.overruns = ticker.overruns
    endpoint.sync_counters()
    return counters
