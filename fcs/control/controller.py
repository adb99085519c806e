"""The flight controller: pilot-command shaping -> outer loops -> NDI inner loop, and its two modes.

Paper §2.2.1: a hard switch selects position mode (references theta_r, x_r, h_r) or velocity mode
(references theta_r, V_r, lambda_r). A switch never jumps the command: the new mode's references and
integrators are initialised from the current state so that the inertial velocity demand the old mode
produces at that state is exactly what the new mode produces:

- position -> velocity: V and lambda stand at the position loops' demand (clamped into Table 2, with a
  note; lambda = 0 below 0.05 m/s, where a hover's demand points anywhere).
- velocity -> position: x_r, h_r := the measured x, h (no ramp), the integral terms I_x, I_h := 0 and the
  transfer terms T_x, T_h := the velocity-mode demand (vx, -vz), which with zero error and no ramp is what the
  loops then produce; the transfer terms decay at each loop's proportional gain, T <- T exp(-k_p dt), so the
  carried-over velocity fades in a few seconds (docs/decisions/guidance.md GDN-6; it sat in the integrators before,
  where k_xi = 0.005 /s^2 held a cruise speed for minutes).

The pitch reference (and any pitch ramp in progress) is common to both modes and survives a switch.
At a steady state (no ramp running) the switch changes tau_c by floating-point rounding only.

The controller's memory is its mode and one flat float array (time, ramps, integral and transfer terms: the layout of
:mod:`fcs.control.kernels`), which the control step's kernel moves on in place; the rare events (reset, commands,
mode switches, the hold) read it as a :class:`_Memory` of :class:`~fcs.control.shaping.Ramp` and store a new one.
Either way it changes only at the end of a call, after every check, so a call that raises
(:class:`SetpointRejected`, ``ValueError``) changes nothing.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from fcs.config import FcsConfig, NdiGains, OuterGains, VehicleConfig
from plumbing.pilot_limits import PilotLimits
from fcs.control import kernels
from fcs.control.kernels import (
    AIRSPEED_RAMP,
    FLIGHT_PATH_RAMP,
    H_INTEGRAL,
    H_RAMP,
    H_TRANSFER,
    MEMORY_SIZE,
    OUT_SIZE,
    THETA_RAMP,
    TIME,
    X_INTEGRAL,
    X_RAMP,
    X_TRANSFER,
    inertial_velocity_ned,
)
from fcs.control.ndi import I_THETA, I_X, I_Z, STATE_SIZE, NdiInnerLoop, check_state, state_values
from fcs.control.outer import check_outer_gains
from fcs.control.shaping import (
    Ramp,
    SetpointRejected,
    altitude_ramp,
    clamp_reference,
    flight_path_ramps_from_velocity_demand,
    pitch_ramp,
    velocity_targets,
    x_ramp,
)
from fcs.records import record

__all__ = ["ControlMode", "ControlOutput", "FlightController", "GAIN_NAMES"]

_LOG = logging.getLogger(__name__)

_DEG_PER_RAD = 180.0 / math.pi

# Parameter name -> (gain group, field). The group is "ndi" (NdiGains) or "outer" (OuterGains).
_GAIN_FIELDS: Mapping[str, tuple[str, str]] = MappingProxyType(
    {
        "NDI_K_U": ("ndi", "k_u_per_s"),
        "NDI_K_W": ("ndi", "k_w_per_s"),
        "NDI_K_Q": ("ndi", "k_q_per_s"),
        "OUT_K_HP": ("outer", "k_h_p_per_s"),
        "OUT_K_HI": ("outer", "k_h_i_per_s2"),
        "OUT_K_THP": ("outer", "k_theta_p_per_s"),
        "OUT_K_XP": ("outer", "k_x_p_per_s"),
        "OUT_K_XI": ("outer", "k_x_i_per_s2"),
    }
)
GAIN_NAMES: tuple[str, ...] = tuple(_GAIN_FIELDS)
"""The gain parameter names accepted by :meth:`FlightController.set_gain` (architecture §5)."""


class ControlMode(enum.IntEnum):
    """Control mode; the value is the HEARTBEAT custom_mode (architecture §5)."""

    POSITION = 0
    VELOCITY = 1


@record
class ControlOutput:
    """One control step's result. Arrays are read-only.

    Attributes
    ----------
    tau_c
        (3,) virtual-control demand [F_X, F_Z, M] (N, N, N m), eq. (18).
    y_ref, y_ref_dot
        (3,) inner-loop references [u_r, w_r, q_r] and their rates (see fcs.control.outer).
    x_ref_m, h_ref_m
        Shaped position references (position mode); the measured position in velocity mode.
    vx_ref_m_per_s, vz_ref_m_per_s
        Inertial NED velocity demand fed to the inner loop (y_ref[:2] is this, rotated into body axes).
    theta_ref_rad
        Shaped pitch reference.
    q_ref_rad_per_s
        Pitch-rate demand (= y_ref[2]).
    mode
        The mode that produced this output.
    """

    tau_c: np.ndarray
    y_ref: np.ndarray
    y_ref_dot: np.ndarray
    x_ref_m: float
    h_ref_m: float
    vx_ref_m_per_s: float
    vz_ref_m_per_s: float
    theta_ref_rad: float
    q_ref_rad_per_s: float
    mode: ControlMode


class _Memory(NamedTuple):
    """Everything the controller remembers between calls (replaced as a whole; immutable)."""

    mode: ControlMode
    time_s: float
    x: Ramp
    h: Ramp
    theta: Ramp
    airspeed: Ramp
    flight_path: Ramp
    x_integral_m_per_s: float
    h_integral_m_per_s: float
    x_transfer_m_per_s: float = 0.0  # the velocity demand a switch to POSITION carried over, decaying (GDN-6)
    h_transfer_m_per_s: float = 0.0  # the same for the climb rate (h_dot, up)


class _Demand(NamedTuple):
    """The outer loops' inertial velocity demand at one state, and what the integrators need."""

    vx_m_per_s: float
    vz_m_per_s: float
    vx_rate_m_per_s2: float
    vz_rate_m_per_s2: float
    x_integral_rate_m_per_s2: float
    h_integral_rate_m_per_s2: float


_RAMPS = (("x", X_RAMP), ("h", H_RAMP), ("theta", THETA_RAMP), ("airspeed", AIRSPEED_RAMP),
          ("flight_path", FLIGHT_PATH_RAMP))


def _packed(memory: _Memory) -> np.ndarray:
    """``memory`` (all but its mode) as the kernel's flat array (:mod:`fcs.control.kernels`' layout)."""
    flat = np.empty(MEMORY_SIZE)
    flat[TIME] = memory.time_s
    for name, index in _RAMPS:
        ramp = getattr(memory, name)
        flat[index:index + 3] = (ramp.value, ramp.target, ramp.rate_per_s)
    flat[X_INTEGRAL] = memory.x_integral_m_per_s
    flat[H_INTEGRAL] = memory.h_integral_m_per_s
    flat[X_TRANSFER] = memory.x_transfer_m_per_s
    flat[H_TRANSFER] = memory.h_transfer_m_per_s
    return flat


def _unpacked(mode: ControlMode, flat: np.ndarray) -> _Memory:
    """The :class:`_Memory` of ``mode`` and the flat array ``flat`` (the inverse of :func:`_packed`)."""
    values = flat.tolist()
    ramps = {name: Ramp(value=values[index], target=values[index + 1], rate_per_s=values[index + 2])
             for name, index in _RAMPS}
    return _Memory(mode=mode, time_s=values[TIME], x_integral_m_per_s=values[X_INTEGRAL],
                   h_integral_m_per_s=values[H_INTEGRAL], x_transfer_m_per_s=values[X_TRANSFER],
                   h_transfer_m_per_s=values[H_TRANSFER], **ramps)


def _params(inner: NdiInnerLoop, outer: OuterGains, limits: PilotLimits) -> np.ndarray:
    """The kernel's constants (gains, the onboard model, the demand's Table 2 clips), read-only."""
    ndi = inner.gains
    params = np.array([ndi.k_u_per_s, ndi.k_w_per_s, ndi.k_q_per_s, outer.k_h_p_per_s, outer.k_h_i_per_s2,
                       outer.k_theta_p_per_s, outer.k_x_p_per_s, outer.k_x_i_per_s2, inner.mass_kg,
                       inner.gravity_m_per_s2, inner.inertia_yy_kg_m2, limits.descent_rate_max_m_per_s,
                       limits.climb_rate_max_m_per_s, limits.airspeed_min_m_per_s, limits.airspeed_max_m_per_s],
                      dtype=float)
    assert params.shape == (kernels.PARAMS_SIZE,)
    params.setflags(write=False)
    return params


def _check_time(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number (got {type(value).__name__})")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite (got {number})")
    return number


class FlightController:
    """NDI flight controller of the paper (§2.2): shaping -> outer loops (§2.2.3) -> NDI (eqs 14-19).

    Parameters
    ----------
    vehicle
        Onboard model constants (mass_kg, gravity_m_per_s2, inertia_yy_kg_m2).
    settings
        ``ndi`` and ``outer`` gains and the ``pilot_limits`` of Table 2.

    Notes
    -----
    Call :meth:`reset` before anything else. Every method that takes a state validates it (shape (6,),
    finite) and raises ``ValueError`` otherwise; the command methods raise :class:`SetpointRejected`
    for bad targets. Either way nothing changes.
    """

    def __init__(self, vehicle: VehicleConfig, settings: FcsConfig) -> None:
        check_outer_gains(settings.outer)
        self._inner = NdiInnerLoop(
            mass_kg=float(vehicle.mass_kg),
            gravity_m_per_s2=float(vehicle.gravity_m_per_s2),
            inertia_yy_kg_m2=float(vehicle.inertia_yy_kg_m2),
            gains=settings.ndi,
        )
        self._outer: OuterGains = settings.outer
        self._limits: PilotLimits = settings.pilot_limits
        self._params = _params(self._inner, self._outer, self._limits)
        self._mode = ControlMode.POSITION
        self._flat: np.ndarray | None = None  # the memory but its mode (module docstring); None before reset
        kernels.warm_up()  # the control step's kernel is loaded when the controller is built, never in a step

    # ------------------------------------------------------------------ properties

    @property
    def inner_loop(self) -> NdiInnerLoop:
        """The NDI inner loop in use (immutable)."""
        return self._inner

    @property
    def mode(self) -> ControlMode:
        """The current control mode."""
        self._require_flat()
        return self._mode

    @property
    def time_s(self) -> float:
        """Controller time: the reset time plus the sum of the update steps."""
        return float(self._require_flat()[TIME])

    # ------------------------------------------------------------------ gains

    def gains(self) -> Mapping[str, float]:
        """The current gains by parameter name (read-only mapping)."""
        groups = {"ndi": self._inner.gains, "outer": self._outer}
        return MappingProxyType(
            {name: float(getattr(groups[group], field)) for name, (group, field) in _GAIN_FIELDS.items()}
        )

    def set_gain(self, name: str, value: float) -> None:
        """Set one gain by parameter name (NDI_K_U .. OUT_K_XI).

        The integral terms are stored in velocity units, so changing an integral gain never jumps the
        demand.

        Raises
        ------
        KeyError
            For an unknown name.
        ValueError
            For a non-finite value or a value <= 0.
        """
        if name not in _GAIN_FIELDS:
            raise KeyError(f"unknown gain {name!r}; known: {', '.join(GAIN_NAMES)}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ValueError(f"gain {name} must be a number (got {type(value).__name__})")
        number = float(value)
        if not math.isfinite(number) or number <= 0.0:
            raise ValueError(f"gain {name} must be finite and > 0 (got {number})")
        group, field = _GAIN_FIELDS[name]
        if group == "ndi":
            new_ndi: NdiGains = dataclasses.replace(self._inner.gains, **{field: number})
            self._inner = dataclasses.replace(self._inner, gains=new_ndi)
        else:
            self._outer = dataclasses.replace(self._outer, **{field: number})
        self._params = _params(self._inner, self._outer, self._limits)
        _LOG.info("gain %s set to %g", name, number)

    # ------------------------------------------------------------------ reset and modes

    def reset(self, state: np.ndarray, t_s: float, mode: ControlMode = ControlMode.POSITION) -> list[str]:
        """Start (or restart) at ``state`` in ``mode``: every reference from the state, integrators 0.

        x, h and theta references := the measured x, h, theta; V and lambda := the measured inertial velocity
        (:func:`~fcs.control.outer.inertial_velocity_ned`; lambda 0 below LOW_SPEED_FLIGHT_PATH_M_PER_S). Each is
        clamped into its Table 2 range; the ramps stand still, so every reference then moves within its rate.

        Returns
        -------
        list of str
            A note for each reference that had to be clamped into the Table 2 limits (e.g. a pitch
            beyond the pitch limit).
        """
        x = check_state(state)
        time_s = _check_time("t_s", t_s)
        mode = ControlMode(mode)
        limits = self._limits
        h_m, notes_h = clamp_reference(
            "altitude", -float(x[I_Z]), limits.altitude_min_m, limits.altitude_max_m, 1.0, "m"
        )
        theta_rad, notes_th = clamp_reference(
            "pitch", float(x[I_THETA]), -limits.pitch_limit_rad, limits.pitch_limit_rad, _DEG_PER_RAD, "deg"
        )
        vx, vz = (0.0, 0.0) if mode == ControlMode.POSITION else inertial_velocity_ned(
            float(x[0]), float(x[1]), float(x[I_THETA]))
        v_ramp, fp_ramp, notes_v = flight_path_ramps_from_velocity_demand(limits, vx, vz)
        notes = notes_h + notes_th + notes_v
        self._store(_Memory(
            mode=mode,
            time_s=time_s,
            x=Ramp.hold(float(x[I_X]), limits.x_rate_limit_m_per_s),
            h=Ramp.hold(h_m, limits.climb_rate_max_m_per_s),
            theta=Ramp.hold(theta_rad, limits.pitch_rate_limit_rad_per_s),
            airspeed=v_ramp,
            flight_path=fp_ramp,
            x_integral_m_per_s=0.0,
            h_integral_m_per_s=0.0,
        ))
        for note in notes:
            _LOG.warning("reset: %s", note)
        return notes

    def set_mode(self, mode: ControlMode | int, state: np.ndarray) -> list[str]:
        """Hard switch (§2.2.1) to ``mode`` without jumping the command (see the module docstring).

        Setting the current mode again changes nothing (a running ramp continues).

        Returns
        -------
        list of str
            Notes for references clamped into the Table 2 limits at the switch.

        Raises
        ------
        ValueError
            For an unknown mode or a bad state.
        """
        new_mode = ControlMode(mode)
        x = check_state(state)
        memory, notes = self._switched(self._require(), new_mode, x)
        self._store(memory)
        return notes

    def hold(self, state: np.ndarray) -> list[str]:
        """The ground-link failsafe's hold: POSITION with x_r, h_r := the measured x, h (h clamped into Table 2).

        The ramps stand still and the x integrator restarts at 0 (what it held flew the vehicle away from the old
        reference; kept, it would keep doing so from the new one); the altitude integrator (the trim of a model
        mismatch) is kept in POSITION and restarts at 0 from VELOCITY, where a switch would fill it with the vertical
        demand. The pitch reference and its ramp are kept. The velocity demand then stays inside Table 2 (see
        :meth:`_demand`). Returns the clamping notes.
        """
        x = check_state(state)
        memory = self._require()
        limits = self._limits
        h_m, notes = clamp_reference(
            "altitude", -float(x[I_Z]), limits.altitude_min_m, limits.altitude_max_m, 1.0, "m"
        )
        if memory.mode != ControlMode.POSITION:
            _LOG.info("mode %s -> %s (hold)", memory.mode.name, ControlMode.POSITION.name)
        self._store(memory._replace(
            mode=ControlMode.POSITION,
            x=Ramp.hold(float(x[I_X]), limits.x_rate_limit_m_per_s),
            h=Ramp.hold(h_m, limits.climb_rate_max_m_per_s),
            x_integral_m_per_s=0.0,
            h_integral_m_per_s=memory.h_integral_m_per_s if memory.mode == ControlMode.POSITION else 0.0,
            x_transfer_m_per_s=0.0,
            h_transfer_m_per_s=0.0,
        ))
        return notes

    def _switched(self, memory: _Memory, new_mode: ControlMode, x: np.ndarray) -> tuple[_Memory, list[str]]:
        if memory.mode == new_mode:
            return memory, []
        demand = self._demand(memory, float(x[I_X]), float(x[I_Z]))
        limits = self._limits
        if new_mode == ControlMode.VELOCITY:
            v_ramp, fp_ramp, notes = flight_path_ramps_from_velocity_demand(
                limits, demand.vx_m_per_s, demand.vz_m_per_s
            )
            new_memory = memory._replace(mode=new_mode, airspeed=v_ramp, flight_path=fp_ramp)
        else:
            h_m, notes = clamp_reference(
                "altitude", -float(x[I_Z]), limits.altitude_min_m, limits.altitude_max_m, 1.0, "m"
            )
            new_memory = memory._replace(
                mode=new_mode,
                x=Ramp.hold(float(x[I_X]), limits.x_rate_limit_m_per_s),
                h=Ramp.hold(h_m, limits.climb_rate_max_m_per_s),
                # Bumpless (FCS-2) through terms that decay at the loops' own pace, not through the integrators,
                # which would hold a cruise speed for minutes at k_xi = 0.005 /s^2 (GDN-6).
                x_integral_m_per_s=0.0,
                h_integral_m_per_s=0.0,
                x_transfer_m_per_s=demand.vx_m_per_s,
                h_transfer_m_per_s=-demand.vz_m_per_s,
            )
        _LOG.info("mode %s -> %s", memory.mode.name, new_mode.name)
        for note in notes:
            _LOG.warning("mode switch: %s", note)
        return new_memory, notes

    # ------------------------------------------------------------------ pilot commands

    def command_position(
        self,
        *,
        x_m: float | None = None,
        h_m: float | None = None,
        x_rate_m_per_s: float | None = None,
        h_rate_m_per_s: float | None = None,
        state: np.ndarray,
    ) -> list[str]:
        """Position-mode targets: ramp x and/or h towards them at the requested rates (magnitudes).

        Switches to POSITION mode first if needed (bumpless). A rate of None means the Table 2 limit;
        a larger rate is clipped to the limit with a note. A target left None keeps its current ramp.

        Returns
        -------
        list of str
            One note per limit applied.

        Raises
        ------
        SetpointRejected
            No target given, a rate without its target, a non-finite value, an altitude outside the
            limits, or a zero rate. Nothing changes.
        ValueError
            For a bad state. Nothing changes.
        """
        x = check_state(state)
        if x_m is None and h_m is None:
            raise SetpointRejected("position command without an x or altitude target: rejected")
        if x_m is None and x_rate_m_per_s is not None:
            raise SetpointRejected("x rate given without an x target: rejected")
        if h_m is None and h_rate_m_per_s is not None:
            raise SetpointRejected("altitude rate given without an altitude target: rejected")
        memory, notes = self._switched(self._require(), ControlMode.POSITION, x)
        if x_m is not None:
            new_x, notes_x = x_ramp(self._limits, memory.x, x_m, x_rate_m_per_s)
            memory = memory._replace(x=new_x)
            notes += notes_x
        if h_m is not None:
            new_h, notes_h = altitude_ramp(self._limits, memory.h, h_m, h_rate_m_per_s)
            memory = memory._replace(h=new_h)
            notes += notes_h
        self._store(memory)
        for note in notes:
            _LOG.info("position command: %s", note)
        return notes

    def command_velocity(self, *, vx_m_per_s: float, vz_m_per_s: float, state: np.ndarray) -> list[str]:
        """Velocity-mode target from an inertial NED velocity: V = +-|v| (sign of vx), lambda = atan(-vz/vx).

        Switches to VELOCITY mode first if needed (bumpless). V and lambda ramp at their Table 2 rate
        limits. V < 0 flies backwards (ACM 2's "reverse at -5 m/s" is vx = -5, vz = 0).

        Raises
        ------
        SetpointRejected
            Non-finite components, V outside the airspeed limits or lambda outside the flight-path
            limits (a vertical velocity has lambda = +-90 deg). Nothing changes.
        """
        x = check_state(state)
        airspeed, flight_path = velocity_targets(self._limits, vx_m_per_s, vz_m_per_s)
        memory, notes = self._switched(self._require(), ControlMode.VELOCITY, x)
        memory = memory._replace(
            airspeed=memory.airspeed.retargeted(airspeed, self._limits.airspeed_rate_limit_m_per_s2),
            flight_path=memory.flight_path.retargeted(flight_path, self._limits.flight_path_rate_limit_rad_per_s),
        )
        self._store(memory)
        return notes

    def command_pitch(self, *, theta_rad: float, rate_rad_per_s: float | None = None) -> list[str]:
        """Pitch target: ramp theta_r towards it at the requested rate (magnitude), in either mode.

        Raises
        ------
        SetpointRejected
            Non-finite, |theta| above the pitch limit, or a zero rate. Nothing changes.
        """
        memory = self._require()
        new_theta, notes = pitch_ramp(self._limits, memory.theta, theta_rad, rate_rad_per_s)
        self._store(memory._replace(theta=new_theta))
        for note in notes:
            _LOG.info("pitch command: %s", note)
        return notes

    # ------------------------------------------------------------------ the control step

    def _demand(self, memory: _Memory, x_m: float, z_m: float) -> _Demand:
        """The current mode's inertial velocity demand and its shaped rate at the position ``x_m``, ``z_m``
        (:func:`fcs.control.kernels.demand_values`, the control step's own).

        In position mode the altitude loop's vertical-speed demand stays inside Table 2's climb/descent envelope,
        and its integrator stops while the demand is clipped (anti-windup): otherwise a thrust-limited climb builds
        an altitude error that asks for -12 m/s and an F_Z far beyond the thrusters. Likewise the horizontal demand
        stays inside the airspeed range (LIM_V_MIN..LIM_V_MAX), its integrator stopped while clipped: a hold taken
        from a moving state asked for -27.8 m/s against LIM_V_MIN = -5."""
        position = memory.mode == ControlMode.POSITION
        return _Demand(*kernels.demand_values(position, _packed(memory).tolist(), self._params.tolist(), x_m, z_m))

    def update(self, state: np.ndarray, dt_s: float, *, hold_integrators: bool = False) -> ControlOutput:
        """One control step: shaping -> outer loops -> NDI (eq. 18); then the references advance by dt_s.

        The output uses the references at the current time and the ramps' current rates; the ramps and
        the integrators (forward Euler, unless ``hold_integrators``: anti-windup while the allocator is
        saturated) then move on to the next step. The arithmetic is one kernel call
        (:func:`fcs.control.kernels.update_kernel`).

        Raises
        ------
        ValueError
            For a bad state or a non-finite or non-positive dt_s. Nothing changes.
        """
        x = np.ascontiguousarray(state, dtype=float)
        if x.shape != (STATE_SIZE,):
            state_values(x)  # raises the shape's error
        dt = _check_time("dt_s", dt_s)
        if dt <= 0.0:
            raise ValueError(f"dt_s must be > 0 (got {dt})")
        flat = self._require_flat()
        mode = self._mode
        out = np.empty(OUT_SIZE)
        if not kernels.run_update(x, mode == ControlMode.POSITION, bool(hold_integrators), dt, flat, self._params,
                                  out):
            state_values(x)  # raises the non-finite entry's error
        out.setflags(write=False)  # tau_c, y_ref and y_ref_dot are read-only views of it
        values = out.tolist()
        return ControlOutput(
            tau_c=out[kernels.TAU_C:kernels.TAU_C + 3],
            y_ref=out[kernels.Y_REF:kernels.Y_REF + 3],
            y_ref_dot=out[kernels.Y_REF_DOT:kernels.Y_REF_DOT + 3],
            x_ref_m=values[kernels.X_REF],
            h_ref_m=values[kernels.H_REF],
            vx_ref_m_per_s=values[kernels.VX_REF],
            vz_ref_m_per_s=values[kernels.VZ_REF],
            theta_ref_rad=values[kernels.THETA_REF],
            q_ref_rad_per_s=values[kernels.Q_REF],
            mode=mode,
        )

    # ------------------------------------------------------------------ memory

    def _require_flat(self) -> np.ndarray:
        if self._flat is None:
            raise RuntimeError("FlightController.reset(state, t_s) must be called first")
        return self._flat

    def _require(self) -> _Memory:
        """The memory as a :class:`_Memory` (for the rare events)."""
        return _unpacked(self._mode, self._require_flat())

    def _store(self, memory: _Memory) -> None:
        """Replace the memory with ``memory`` (a new flat array: a copy of the controller keeps its own)."""
        self._flat = _packed(memory)
        self._mode = memory.mode
