"""The FCS process loop on either clock: what drives the links and the control step.

- lockstep: wait on both sockets (``select``, never a clock sleep); each new state is answered with exactly
  one command (:class:`fcs.scheduler.LockstepScheduler`), duplicates from the cache; states are not answered
  until the FCS has been armed once (simulation time starts at arm) but the ground link is served meanwhile.
  The wall-time duties (:meth:`FcsLinks.housekeeping`: idle heartbeat, ground watchdog, rejection reports) run
  at most every HOUSEKEEPING_PERIOD_S, not once per state (~8 us each, a few steps' worth per period).
  A state whose time is neither a re-send nor one period on is dropped (``time_jumps``).
- real time: absolute 10 ms ticks (:class:`fcs.scheduler.RealTimeScheduler`); each tick drains both sockets,
  steps with the newest state and sends the command (:class:`NewestState`). A lone state more than 1 s ahead of
  the newest is dropped (``time_jumps``); the next one that follows it within 1 s confirms the jump (a stall of
  the FCS or of the plant, lost datagrams) and the FCS re-synchronises to it (``resyncs``, a STATUSTEXT), so
  no gap can wedge it. A tick receives only on the sockets one ``select`` finds readable; the wall-time
  housekeeping runs every 10th tick (and on every tick without a step). The tick grid follows the plant's
  states so they arrive just before each tick (:mod:`fcs.phase`).
"""

from __future__ import annotations

import logging
import select
import threading
import time
from typing import Any

from fcs.app import StepOutput
from fcs.clock import Clock, LockstepClock
from fcs.faults import Severity
from fcs.mavlink.link import FcsLinks
from fcs.mavlink.telemetry import StatusText
from fcs.mavlink.sensor_messages import carry_over
from fcs.scheduler import LockstepScheduler, LoopStats, RealTimeScheduler
from fcs.step.state_source import PlantState, SensorState
from fcs.phase import LEAD_S, SAMPLES, PhaseLock
from fcs.tick_parts import TickParts
from plumbing.affinity import pin_lockstep
from plumbing.busy_poll import BusyPoll
from plumbing.step_trace import StepTrace
from plumbing.stop_event import StopEvent

__all__ = ["FcsRuntime", "NewestState"]

LOGGER = logging.getLogger(__name__)

REALTIME_JUMP_USEC = 1_000_000  # real time: a state more than 1 s ahead of the newest is a jump
REALTIME_SIM_BUDGET = 512  # real time: messages per tick from the (pinned) plant: a stall's backlog drains in one tick
WAIT_SLICE_S = 0.05
REALTIME_HOUSEKEEPING_TICKS = 10  # real time: the wall-time duties at 10 Hz (docs/decisions/timing.md TIM-3)
TICK_PARTS = ("wait", "poll ground", "poll sim", "step", "answer", "telemetry", "housekeeping", "finish")
HOUSEKEEPING_PERIOD_S = 0.005  # lockstep: links.housekeeping at most this often (docs/decisions/timing.md TIM-3)
TRACE_POINTS = ("state in", "stepped", "answered", "telemetry sent", "waiting")  # lockstep (plumbing/step_trace.py)
STATE_IN, STEPPED, ANSWERED, TELEMETRY_SENT, WAITING = range(len(TRACE_POINTS))


class NewestState:
    """Real time: the newest state from the plant, and the rule that re-synchronises after a gap.

    A state more than ``jump_usec`` ahead of the newest is held, not taken (one outlier changes nothing); the
    next state that follows the held one by at most ``jump_usec`` confirms it and is taken: a re-sync. A rule
    that two consecutive states satisfy cannot wedge the FCS, whatever the gap.
    """

    def __init__(self, jump_usec: int = REALTIME_JUMP_USEC) -> None:
        self._jump_usec = jump_usec
        self._newest: PlantState | SensorState | None = None
        self._held: PlantState | SensorState | None = None  # a jump waiting for the state that confirms it
        self._last_used = -1

    def offer(self, state: PlantState | SensorState) -> int | None:
        """Take ``state`` (None), drop it as a lone jump (0), or re-sync to it (the gap in us)."""
        newest = self._newest
        if newest is None:
            self._newest = state
            return None
        if state.time_usec > newest.time_usec + self._jump_usec:
            held = self._held
            if held is None or not 0 < state.time_usec - held.time_usec <= self._jump_usec:
                self._held = state
                return 0
            self._held = None
            self._newest = carry_over(held, state)  # type: ignore[assignment]
            return state.time_usec - newest.time_usec
        self._held = None
        if newest.time_usec != self._last_used:
            state = carry_over(newest, state)  # type: ignore[assignment]  # GPS fixes of a step never stepped
        self._newest = state
        return None

    def take(self) -> PlantState | SensorState | None:
        """The newest state if it has not been stepped yet (it is then marked used), else None."""
        state = self._newest
        if state is None or state.time_usec == self._last_used:
            return None
        self._last_used = state.time_usec
        return state


class FcsRuntime:
    """The FCS process loop on either clock.

    Parameters
    ----------
    links
        Endpoints and dispatch.
    stop
        Set to end the loop (signal handlers, tests).
    """

    def __init__(self, links: FcsLinks, stop: threading.Event, spin_s: float = 0.0) -> None:
        self.links = links
        self.app = links.app
        self.stop = stop
        self.stats = LoopStats()
        self.busy = BusyPoll(spin_s)  # lockstep: busy-poll this long before blocking (0: block at once)

    def run_lockstep(self) -> None:
        """Lockstep: answer each state once (after the first arm), serve the ground link meanwhile."""
        clock = LockstepClock()
        sched: LockstepScheduler[StepOutput] = LockstepScheduler(clock, stats=self.stats)
        links = self.links
        period_ms = self.app.config.control_period_s * 1000.0

        period_usec = int(round(self.app.config.control_period_s * 1e6))
        trace = StepTrace.from_environment("fcs", TRACE_POINTS)
        gated: list[PlantState | SensorState] = []  # the newest state before the first arm, answered at the arm

        def on_state(state: PlantState | SensorState) -> None:
            if trace is not None:
                trace.mark(STATE_IN)
            if not self.app.armed_once:
                links.counters.gated_states += 1
                gated[:] = [state]
                return
            last = sched.cached_time_usec
            if last is not None and state.time_usec != last and state.time_usec != last + period_usec:
                links.counters.time_jumps += 1  # lockstep: a re-send or exactly one period later, nothing else
                LOGGER.debug("state at t=%d us dropped (last answered %d us)", state.time_usec, last)
                return

            def step() -> StepOutput:
                out = self.app.step(state, state.time_usec * 1e-6)
                if out is None:
                    raise _NoAnswer()
                return out

            try:
                out, fresh = sched.answer(state.time_usec, step)
            except _NoAnswer:
                return
            if trace is not None:
                trace.mark(STEPPED)
            links.send_answer(out)
            if trace is not None:
                trace.mark(ANSWERED)
            if fresh:
                links.load_permille = int(round(self.stats.last_compute_s * 1000.0 / period_ms * 1000.0))
                links.send_step_telemetry(out)
                if trace is not None:
                    trace.mark(TELEMETRY_SENT)
            else:
                links.counters.duplicates += 1

        links.on_state = on_state
        if self.busy.window_s > 0.0:  # busy-polling: one run on the machine, the plant on another core (affinity.py)
            pin_lockstep("fcs", links.sim.spec.port)
        LOGGER.info("lockstep: simulation %s, ground %s (states answered once armed)", links.sim.url, links.gcs.url)
        readers = [links.sim, links.gcs]

        def poll_readers() -> list[Any]:
            return select.select(readers, [], [], 0.0)[0]

        waited = [*readers, self.stop] if isinstance(self.stop, StopEvent) else readers  # a stop wakes the wait
        housekeeping_due_s = 0.0
        while not self.stop.is_set():
            now_s = time.perf_counter()
            if now_s >= housekeeping_due_s:  # wall-time duties: not before each of ~3 000 states a second
                links.housekeeping()
                housekeeping_due_s = now_s + HOUSEKEEPING_PERIOD_S
            if trace is not None:
                trace.mark(WAITING)
            readable = [r for r in readers if r.pending]  # a poll's budget left these: no select would tell
            if not readable and self.busy.window_s > 0.0:  # no call at all when it blocks at once (campaigns)
                readable = self.busy.spin(poll_readers) or []
            if not readable:
                readable, _, _ = select.select(waited, [], [], WAIT_SLICE_S)
            if links.gcs in readable:
                links.poll(links.gcs)
                if gated and self.app.armed_once:  # not at the plant's next re-send, up to 0.2 s later (WIR-1)
                    on_state(gated.pop())
            if links.sim in readable:
                links.poll(links.sim)
        if trace is not None:
            trace.write()

    def run_realtime(self, clock: Clock) -> None:
        """Real time: absolute 10 ms ticks; each tick uses the newest state; no command before the first arm."""
        links = self.links
        period = self.app.config.control_period_s
        sched = RealTimeScheduler(clock, period_s=period, stats=self.stats)
        newest = NewestState()

        def on_state(state: PlantState | SensorState) -> None:
            gap_usec = newest.offer(state)
            if gap_usec == 0:
                links.counters.time_jumps += 1
                LOGGER.debug("state at t=%d us held (more than 1 s ahead of the newest)", state.time_usec)
            elif gap_usec is not None:
                links.counters.resyncs += 1
                text = (f"real time re-synchronised: the plant's state jumped {gap_usec * 1e-6:.2f} s "
                        f"(a stall or lost datagrams); flying on the newest")
                LOGGER.warning("%s", text)
                links.send_ground([StatusText(int(Severity.WARNING), text)])

        links.on_state = on_state
        LOGGER.info("real time: simulation %s, ground %s", links.sim.url, links.gcs.url)
        parts = TickParts.from_environment(TICK_PARTS)
        mark = parts.mark if parts is not None else _no_mark
        readers = [links.sim, links.gcs]
        housekeeping_due = 0  # tick index of the next housekeeping
        phase = PhaseLock(period)
        sched.start()  # tick 0 due one period from now (fcs/scheduler.py)
        try:
            while not self.stop.is_set():
                if phase.sampling(due_s := sched.next_due_s):
                    _follow_plant(phase, sched, clock, links.sim, due_s)
                tick = sched.wait_next_tick()
                mark()
                t_s = tick.index * period
                readable = _readable(readers)
                if links.gcs in readable:
                    links.poll(links.gcs)
                mark()
                if links.sim in readable:
                    links.poll(links.sim, REALTIME_SIM_BUDGET)
                mark()
                state = newest.take()
                if parts is not None:
                    parts.count("ticks without a new state" if state is None else "ticks with a new state")
                out = self.app.step(state, t_s)
                mark()
                if out is not None:
                    if self.app.armed_once:  # as in lockstep, no command before the first arm (docs/decisions/wire.md WIR-1)
                        links.send_answer(out)
                    elif state is not None:
                        links.counters.gated_states += 1
                mark()
                if out is not None:
                    links.send_step_telemetry(out)
                mark()
                if out is None or tick.index >= housekeeping_due:  # with no step telemetry, every tick
                    links.housekeeping()
                    housekeeping_due = tick.index + REALTIME_HOUSEKEEPING_TICKS
                mark()
                overran = sched.finish_tick(tick)
                self.app.report_overrun(t_s, overran)
                links.load_permille = int(round(self.stats.last_compute_s / period * 1000.0))
                mark()
        finally:
            if parts is not None:
                parts.counts["phase shifts"] = phase.shifts
                parts.counts["phase estimates too scattered"] = phase.unsteady
                parts.write()


def _follow_plant(phase: PhaseLock, sched: RealTimeScheduler, clock: Clock, sim: Any, due_s: float) -> None:
    """Wait (``select``) for the plant's state until the tick due at ``due_s``; from its arrival, the phase lock may
    move the tick grid (:mod:`fcs.phase`). The rest of the wait is the scheduler's."""
    timeout_s = due_s - clock.now_s()
    if timeout_s <= 0.0:
        return
    readable, _, _ = select.select([sim], [], [], timeout_s)
    if not readable:
        return
    arrived_s = clock.now_s()
    shift_s = phase.sample(due_s, due_s - arrived_s)
    if shift_s is not None and due_s + shift_s > clock.now_s():
        sched.shift(shift_s)
        phase.shifts += 1
        LOGGER.info("real time: tick grid moved %+.2f ms: the plant's states arrived %.2f ms before the tick "
                    "(median of %d, spread %.2f ms), now %.1f ms", shift_s * 1e3, phase.last_median_s * 1e3,
                    SAMPLES, phase.last_spread_s * 1e3, LEAD_S * 1e3)


def _readable(readers: list[Any]) -> list[Any]:
    """The endpoints with something to dispatch: a poll's leftovers, or the socket readable now (one ``select``
    for both, so an empty socket costs no receive call)."""
    readable, _, _ = select.select(readers, [], [], 0.0)
    return readable + [r for r in readers if r.pending and r not in readable]


def _no_mark() -> None:
    """Tick parts not measured (:mod:`fcs.tick_parts`)."""


class _NoAnswer(Exception):
    """The app could not produce a command for this state (no valid state yet)."""
