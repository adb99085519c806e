"""A scripted lockstep FCS peer for tests: listens (udpin) on the FCS port of an instance and answers each
state the plant sends with a command from a given function.

It records every state received (time_usec, state, actuator positions), answers a re-sent state (same
time_usec) from its cache, can go silent for a while and resume, and can send COMMAND_LONG.
It never sleeps: every wait is a receive loop on a condition with a monotonic timeout.

Usage::

    peer = LockstepPeer.open(u_min, u_max, command_fn=constant_command(u_trim))
    ... start ``python -m sitl --instance peer.instance ...`` ...
    assert peer.serve(lambda p: len(p.samples) >= 100, timeout_s=30.0)
    peer.close()
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ground.launch import find_free_instance
from ground.ports import sim_port
from plumbing import dialect
from plumbing.dialect import mavlink2
from plumbing.ports import MAX_INSTANCE

STEP_USEC = 10_000
PLANT_SYSID = 1
PLANT_COMPID = mavlink2.MAV_COMP_ID_USER1
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
LOCKSTEP_FLAG = 1


@dataclass(frozen=True)
class StateSample:
    """One state as the plant sent it: ODOMETRY decoded to [u, w, q, theta, x, z] and the actuator positions."""

    time_usec: int
    state: np.ndarray
    actuator_position: np.ndarray

    @property
    def time_s(self) -> float:
        """Simulation time in seconds."""
        return self.time_usec * 1e-6


CommandFn = Callable[[StateSample], np.ndarray]


def constant_command(u_si: np.ndarray) -> CommandFn:
    """A command function that always answers ``u_si`` (SI, ordered as u)."""
    fixed = np.array(u_si, dtype=float)
    return lambda _sample: fixed


def normalise(u_si: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """SI -> HIL_ACTUATOR_CONTROLS: c = 2 (u - umin) / (umax - umin) - 1 (docs/architecture.md §5)."""
    return 2.0 * (np.asarray(u_si, dtype=float) - u_min) / (u_max - u_min) - 1.0


def decode_odometry(message: Any) -> np.ndarray:
    """ODOMETRY -> [u, w, q, theta, x, z] (q = [cos(theta/2), 0, sin(theta/2), 0])."""
    qw, _qx, qy, _qz = message.q
    theta = 2.0 * math.atan2(qy, qw)
    return np.array([message.vx, message.vz, message.pitchspeed, theta, message.x, message.z], dtype=float)


@dataclass
class LockstepPeer:
    """The scripted peer. Create it with :meth:`open` (binds the FCS port of a free instance).

    Attributes
    ----------
    samples : list[StateSample]
        Every distinct state received, in order of arrival (a re-sent state is recorded once).
    received : list[StateSample]
        Every state received, re-sends included.
    duplicates : int
        States received again with a time_usec already seen (re-sends).
    gaps : int
        New states whose time_usec is not the previous one + 10000 (a lost or repeated step).
    acks : list
        COMMAND_ACK messages received.
    other : list
        Any other message received from the plant.
    armed : bool
        Mode bit 128 of the answers.
    """

    instance: int
    u_min: np.ndarray
    u_max: np.ndarray
    command_fn: CommandFn
    conn: Any
    armed: bool = True
    samples: list[StateSample] = field(default_factory=list)
    received: list[StateSample] = field(default_factory=list)
    duplicates: int = 0
    gaps: int = 0
    answers_sent: int = 0
    acks: list[Any] = field(default_factory=list)
    other: list[Any] = field(default_factory=list)
    _cache: dict[int, tuple[list[float], int]] = field(default_factory=dict)
    _positions: dict[int, np.ndarray] = field(default_factory=dict)
    _answering: bool = True

    @classmethod
    def open(
        cls,
        u_min: np.ndarray,
        u_max: np.ndarray,
        command_fn: CommandFn,
        instance: int | None = None,
        armed: bool = True,
    ) -> LockstepPeer:
        """Listen on ``udpin:127.0.0.1:14560 + 20 N`` (N = ``instance`` or a free one) as the FCS (1/1)."""
        number = find_free_instance(low=200, high=MAX_INSTANCE) if instance is None else instance
        conn = dialect.connection(
            f"udpin:127.0.0.1:{sim_port(number)}", source_system=1, source_component=1
        )
        return cls(number, np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float), command_fn, conn, armed)

    @property
    def answering(self) -> bool:
        """False while the peer is silent (inside :meth:`go_silent` or ``serve(answer=False)``)."""
        return self._answering

    @property
    def n_actuators(self) -> int:
        """2n."""
        return self.u_min.shape[0]

    def close(self) -> None:
        """Close the socket."""
        self.conn.close()

    # ------------------------------------------------------------------ receive loop

    def serve(self, until: Callable[[LockstepPeer], bool], timeout_s: float, answer: bool = True) -> bool:
        """Receive (and answer, unless ``answer`` is False) until ``until(self)`` holds or ``timeout_s`` of
        monotonic time passes. Returns whether the condition was met."""
        self._answering = answer
        deadline_s = time.monotonic() + timeout_s
        try:
            while not until(self):
                remaining_s = deadline_s - time.monotonic()
                if remaining_s <= 0.0:
                    return False
                self.conn.select(min(remaining_s, 0.05))
                self._drain()
            return True
        finally:
            self._answering = True

    def go_silent(self, silence_s: float, min_resends: int | None = None) -> tuple[int, float]:
        """Stop answering until ``silence_s`` of monotonic time have passed in the receive loop (or, if
        given, ``min_resends`` re-sent states have arrived first). Returns (re-sends seen, seconds silent)."""
        start_duplicates = self.duplicates
        start_s = time.monotonic()

        def done(peer: LockstepPeer) -> bool:
            if min_resends is not None and peer.duplicates - start_duplicates >= min_resends:
                return True
            return time.monotonic() - start_s >= silence_s

        self.serve(done, timeout_s=silence_s + 1.0, answer=False)
        return self.duplicates - start_duplicates, time.monotonic() - start_s

    def _drain(self) -> None:
        while True:
            message = self.conn.recv_msg()
            if message is None:
                return
            self._handle(message)

    def _handle(self, message: Any) -> None:
        kind = message.get_type()
        if kind == "ACTUATOR_OUTPUT_STATUS":
            self._positions[message.time_usec] = np.array(message.actuator[: message.active], dtype=float)
        elif kind == "ODOMETRY":
            self._on_state(message)
        elif kind == "COMMAND_ACK":
            self.acks.append(message)
        else:
            self.other.append(message)

    def _on_state(self, message: Any) -> None:
        time_usec = int(message.time_usec)
        positions = self._positions.get(time_usec)
        if positions is None:  # the status of this step was lost or never sent
            positions = np.full(self.n_actuators, np.nan)
        sample = StateSample(time_usec, decode_odometry(message), positions)
        self.received.append(sample)
        if time_usec in self._cache:
            self.duplicates += 1
        else:
            if self.samples and time_usec != self.samples[-1].time_usec + STEP_USEC:
                self.gaps += 1
            self.samples.append(sample)
            u_si = np.asarray(self.command_fn(sample), dtype=float)
            controls = list(normalise(u_si, self.u_min, self.u_max)) + [0.0] * (16 - self.n_actuators)
            self._cache[time_usec] = (controls, ARMED if self.armed else 0)
        if self._answering:
            controls, mode = self._cache[time_usec]
            self.send_controls(time_usec, controls, mode)

    # ------------------------------------------------------------------ sending

    def send_controls(self, time_usec: int, controls: list[float], mode: int = ARMED, flags: int = LOCKSTEP_FLAG) -> None:
        """Send one HIL_ACTUATOR_CONTROLS (16 normalised channels) as it is."""
        padded = list(controls) + [0.0] * (16 - len(controls))
        self.conn.mav.hil_actuator_controls_send(time_usec, padded, mode, flags)
        self.answers_sent += 1

    def send_command_long(
        self,
        command: int,
        params: tuple[float, float, float, float, float, float, float],
        target_system: int = PLANT_SYSID,
        target_component: int = PLANT_COMPID,
    ) -> None:
        """Send a COMMAND_LONG to the plant (only possible once the plant has sent something)."""
        self.conn.mav.command_long_send(target_system, target_component, command, 0, *params)

    def inject_failure(
        self, unit: int, failure_type: int, instance: int, factor: float = 0.0, effect_time_s: float = math.nan
    ) -> None:
        """MAV_CMD_INJECT_FAILURE with the parameters of docs/architecture.md §5 (param6 = 0: physical)."""
        self.send_command_long(
            mavlink2.MAV_CMD_INJECT_FAILURE,
            (float(unit), float(failure_type), float(instance), factor, effect_time_s, 0.0, 0.0),
        )

    def sample_at(self, time_usec: int) -> StateSample:
        """The recorded state of a given time_usec."""
        for sample in self.samples:
            if sample.time_usec == time_usec:
                return sample
        raise KeyError(time_usec)
