"""The plant: actuators + failures + rigid body, advanced at the physics step (docs/architecture.md §4).

One control period (``step``, 10 ms by default) with the command held (ZOH) is an integer number of physics
steps (1 ms by default). Each physics step first advances the actuators (``sitl.actuators``), then maps their
measured positions to physical values through the failures (``sitl.failures``), then integrates eqs (6)-(11)
with RK4, the physical actuator values taken as linear in time across the step (``sitl.rigid_body``).

The plant never trusts its command: it must be finite and of length 2n (otherwise ValueError and nothing
changes), and it is clipped into the position limits on entry.
"""

from __future__ import annotations

import logging
import math
from operator import attrgetter

import numpy as np

from sitl import step_kernel
from sitl.actuators import ActuatorBank
from sitl.config import PlantVehicle
from sitl.failures import FailureTable, inject
from sitl.rigid_body import STATE_SIZE, RigidBody, integrator, warm_up
from sitl.steps import CONTROL_PERIOD_S, step_count

__all__ = ["Plant", "hover_trim", "CONTROL_PERIOD_S", "HOVER_ALTITUDE_M"]

_LOG = logging.getLogger(__name__)

#: Altitude of the trimmed hover of :func:`hover_trim`.
HOVER_ALTITUDE_M = 1000.0


def hover_trim(vehicle: PlantVehicle) -> tuple[np.ndarray, np.ndarray]:
    """Trimmed hover at h = 1000 m for the plant's truth parameters.

    Tilts at 90 deg; thrusts T solving sum s_i T_i = m g and sum x_i s_i T_i = 0 (zero F_X, F_Z + m g and M in
    eqs (6)-(8) at theta = 0) with minimum norm ||T||. For the paper vehicle without override this is
    u0 = [m g / 2, m g / 2, 90 deg, 90 deg].

    Parameters
    ----------
    vehicle
        The plant's vehicle (truth moment arms and thrust scales are used).

    Returns
    -------
    (state, u)
        state = [0, 0, 0, 0, 0, -1000] and u (2n,).

    Raises
    ------
    ValueError
        No exact trim (e.g. all thrusters at one x), or it lies outside the thrust or tilt limits.
    """
    n = vehicle.n_thrusters
    scale = vehicle.thrust_scale
    a = np.vstack([scale, vehicle.position_x_m * scale])
    b = np.array([vehicle.mass_kg * vehicle.gravity_m_per_s2, 0.0])
    thrust = np.linalg.pinv(a) @ b
    residual = a @ thrust - b
    if np.max(np.abs(residual)) > 1e-9 * b[0]:
        raise ValueError(f"vehicle {vehicle.name!r}: no hover trim with zero moment (residual {residual})")
    u = np.concatenate([thrust, np.full(n, math.pi / 2.0)])
    if np.any(u < vehicle.u_min) or np.any(u > vehicle.u_max):
        raise ValueError(f"vehicle {vehicle.name!r}: hover trim {u} lies outside the actuator limits")
    state = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -HOVER_ALTITUDE_M])
    return state, u


class Plant:
    """The simulated vehicle.

    Parameters
    ----------
    vehicle
        Truth parameters (``sitl.config.load_vehicle``).
    physics_dt_s
        Physics step; must divide the 10 ms control period exactly.
    initial_state
        (6,) [u, w, q, theta, x, z]; default the hover trim state (h = 1000 m).
    initial_u
        (2n,) initial actuator positions (rates 0), inside the position limits; also the initial
        ``actuator_command``. Default: the hover trim.

    Raises
    ------
    ValueError
        Bad physics step, or an initial value of the wrong shape, non-finite or outside the limits.
    """

    def __init__(self, vehicle: PlantVehicle, physics_dt_s: float = 0.001,
                 initial_state: np.ndarray | None = None, initial_u: np.ndarray | None = None) -> None:
        if not (isinstance(physics_dt_s, (int, float)) and math.isfinite(physics_dt_s) and physics_dt_s > 0.0):
            raise ValueError(f"physics_dt_s must be finite and > 0 (got {physics_dt_s!r})")
        step_count(CONTROL_PERIOD_S, float(physics_dt_s), "the control period")
        self._vehicle = vehicle
        self._physics_dt_s = float(physics_dt_s)
        m = vehicle.n_actuators
        if initial_state is None or initial_u is None:
            trim_state, trim_u = hover_trim(vehicle)
            initial_state = trim_state if initial_state is None else initial_state
            initial_u = trim_u if initial_u is None else initial_u
        state = np.array(initial_state, dtype=float)
        if state.shape != (STATE_SIZE,) or not np.all(np.isfinite(state)):
            raise ValueError(f"initial_state must be 6 finite values (got {initial_state!r})")
        u0 = np.array(initial_u, dtype=float)
        if u0.shape != (m,) or not np.all(np.isfinite(u0)):
            raise ValueError(f"initial_u must be {m} finite values (got {initial_u!r})")
        if np.any(u0 < vehicle.u_min) or np.any(u0 > vehicle.u_max):
            raise ValueError(f"initial_u {u0} lies outside the actuator limits [{vehicle.u_min}, {vehicle.u_max}]")
        self._body = RigidBody(vehicle.mass_kg, vehicle.gravity_m_per_s2, vehicle.inertia_yy_kg_m2,
                               vehicle.position_x_m, vehicle.thrust_scale)
        warm_up()  # the kernels are loaded here, never in a physics step
        step_kernel.warm_up()
        self._bank = ActuatorBank(vehicle.omega_n_rad_per_s, vehicle.zeta, vehicle.u_min, vehicle.u_max,
                                  vehicle.rate_limit, self._physics_dt_s, position=u0)
        self._state = state
        self._command = u0.copy()
        self._physics_steps = 0
        self._thrust_scale = np.array(vehicle.thrust_scale, dtype=float)
        self._position_x = np.array(vehicle.position_x_m, dtype=float)
        self._constants = (float(vehicle.mass_kg), float(vehicle.gravity_m_per_s2), float(vehicle.inertia_yy_kg_m2))
        self._set_failures(FailureTable.healthy(vehicle.n_thrusters))
        self._period = _PeriodBuffers(m, vehicle.n_thrusters, 0)
        self._point = _PointBuffers(m, vehicle.n_thrusters)
        self._bounds = np.ascontiguousarray(np.stack([vehicle.u_min, vehicle.u_max]), dtype=float)
        self._physical_kernel = step_kernel.physical()
        self._physical = self._physical_now()

    # ------------------------------------------------------------------------------------- read access

    vehicle = property(attrgetter("_vehicle"), doc="The truth parameters.")
    physics_dt_s = property(attrgetter("_physics_dt_s"), doc="Physics (RK4 and actuator) step.")

    @property
    def time_s(self) -> float:
        """Simulation time: physics steps taken times the physics step (no accumulated rounding)."""
        return self._physics_steps * self._physics_dt_s

    state = property(lambda plant: plant._state.copy(), doc="(6,) [u, w, q, theta, x, z] (a copy).")
    actuator_position = property(attrgetter("_bank.position"), doc="(2n,) measured actuator positions, ordered as u "
                                                                   "(OFF fans read 0; WRONG reads the nominal value).")
    actuator_velocity = property(attrgetter("_bank.velocity"), doc="(2n,) measured actuator rates.")
    actuator_physical = property(lambda plant: plant._physical.copy(),
                                 doc="(2n,) physical actuator values the rigid body feels (differs from the reading "
                                     "under WRONG / OFF).")
    actuator_command = property(lambda plant: plant._command.copy(),
                                doc="(2n,) the last command applied (after clipping into the position limits).")
    failure_code = property(lambda plant: plant._failures.code.copy(),
                            doc="(2n,) int8 MAVLink FAILURE_TYPE per actuator (0 = healthy).")
    failure_factor = property(lambda plant: plant._failures.factor.copy(),
                              doc="(2n,) WRONG / SLOW factor per actuator (1 where unused).")

    def forces(self) -> np.ndarray:
        """(3,) [F_X, F_Z, M] from the physical actuator values now (docs/architecture.md §0,
        :func:`sitl.step_kernel.forces_row`)."""
        point = self._point
        point.nodes[0] = self._physical
        point.kernel(0, point.nodes, self._vehicle.n_thrusters, self._thrust_scale, self._position_x, point.taus)
        return point.taus[0].copy()

    def state_derivative(self) -> np.ndarray:
        """(6,) eqs (6)-(11) at the current state and physical actuator values."""
        return self._body.derivative(self._state, self.forces())

    # ------------------------------------------------------------------------------------------ update

    def _set_failures(self, table: FailureTable) -> None:
        """Install a failure table and the (3, 2n) code / factor / anchor array the period kernel reads."""
        self._failures = table
        self._fail = np.ascontiguousarray(np.stack([table.code.astype(float), table.factor, table.anchor]))

    def _physical_now(self) -> np.ndarray:
        """(2n,) the physical values of the measured positions now, under the installed failures
        (:func:`sitl.step_kernel.physical_rows`)."""
        position = self._bank.position.reshape(1, -1)
        out = np.empty_like(position)
        self._physical_kernel(position, 1, self._vehicle.n_thrusters, self._bounds, self._fail, out)
        return out[0]

    def _command_array(self, u_cmd: np.ndarray) -> np.ndarray:
        """A float copy of the command; ValueError unless it is 2n numbers."""
        m = self._vehicle.n_actuators
        try:
            command = np.array(u_cmd, dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(f"actuator command must be {m} numbers (got {u_cmd!r})") from error
        if command.shape != (m,):
            raise ValueError(f"actuator command must have shape ({m},) (got {command.shape})")
        return command

    def validate_command(self, u_cmd: np.ndarray) -> np.ndarray:
        """The command as the plant will apply it: checked (2n finite values) and clipped into the limits.

        Raises
        ------
        ValueError
            Wrong shape or a non-finite entry.
        """
        command = self._command_array(u_cmd)
        if not np.all(np.isfinite(command)):
            raise ValueError(f"actuator command must be finite (got {command})")
        return np.minimum(np.maximum(command, self._vehicle.u_min), self._vehicle.u_max)

    def step(self, u_cmd: np.ndarray, dt_s: float = CONTROL_PERIOD_S) -> None:
        """Integrate one control period with ``u_cmd`` held (ZOH).

        The command is checked and clipped as :meth:`validate_command` does; the actuators, the failures and the
        forces of the whole period are one kernel (:mod:`sitl.step_kernel`), then the RK4 loop (:mod:`sitl.rigid_body`).

        Parameters
        ----------
        u_cmd
            (2n,) actuator command [T_1..T_n, Gamma_1..Gamma_n] (N, rad); clipped into the position limits.
        dt_s
            Period; a positive integer multiple of the physics step.

        Raises
        ------
        ValueError
            Bad command or period; the plant is unchanged.
        """
        command = self._command_array(u_cmd)
        m = command.shape[0]
        period = self._period
        if dt_s != period.dt_s:
            count = step_count(float(dt_s), self._physics_dt_s, "dt_s")
            period = self._period = _PeriodBuffers(m, self._vehicle.n_thrusters, count, dt_s)
        count = period.count
        bounds, coeffs, powers, position, velocity = self._bank.period_arrays(count)
        if not period.kernel(command, count, self._physics_dt_s, bounds, coeffs, powers, self._fail,
                             self._thrust_scale, self._position_x, position, velocity, period.xs, period.vs,
                             period.nodes, period.taus):
            raise ValueError(f"actuator command must be finite (got {command})")
        self._state = np.array(period.rk4(self._state, period.taus, count, self._physics_dt_s, *self._constants))
        self._physical = period.nodes[count].copy()  # the physical values of the new position (the kernel's)
        self._command = command
        self._physics_steps += count

    def inject(self, unit: str | int, kind: str | int, instance: int, factor: float = 0.0) -> tuple[int, ...]:
        """Inject (or clear, kind OK) a physical failure now (``sitl.failures`` for what each kind does).

        Parameters
        ----------
        unit
            ``"thrust"`` / ``"tilt"`` (or MAVLink 101 / 102).
        kind
            FailureKind, its name, or its MAVLink FAILURE_TYPE number (0 OK, 1 OFF, 2 STUCK, 4 WRONG, 5 SLOW).
        instance
            1-based thruster number; 0 = all thrusters.
        factor
            WRONG: effectiveness factor in [0, 2]; SLOW: rate-limit factor in (0, 1]; unused otherwise.

        Returns
        -------
        tuple of int
            The actuator indices (ordered as u) affected.

        Raises
        ------
        sitl.failures.FailureError
            UnsupportedFailureError, FailureInstanceError or FailureFactorError; nothing is changed.
        """
        table, position, velocity, indices = inject(
            self._failures, unit, kind, instance, factor, self._bank.position, self._bank.velocity, self._physical)
        for j in indices:
            self._bank.set_state(int(j), float(position[j]), float(velocity[j]))
        self._set_failures(table)
        self._physical = self._physical_now()
        _LOG.info("t = %.3f s: failure %s on %s instance %d (factor %g) -> actuator indices %s (0-based, ordered as u)",
                  self.time_s, kind, unit, instance, factor, [int(j) for j in indices])
        return tuple(int(j) for j in indices)


class _PeriodBuffers:
    """The kernel and the work arrays of one control period of ``count`` physics steps (reused every step)."""

    def __init__(self, m: int, n: int, count: int, dt_s: float = math.nan) -> None:
        self.kernel = step_kernel.period()
        self.rk4 = integrator()
        self.count = count
        self.dt_s = dt_s  # NaN until the first step: never equal, so the first step computes the count
        self.xs = np.empty((count + 1, m))
        self.vs = np.empty((count + 1, m))
        self.nodes = np.empty((2 * count + 1, m))
        self.taus = np.empty((2 * count + 1, 3))


class _PointBuffers:
    """The kernel and the work arrays of :meth:`Plant.forces` (one point)."""

    def __init__(self, m: int, n: int) -> None:
        self.kernel = step_kernel.point_forces()
        self.nodes = np.empty((1, m))
        self.taus = np.empty((1, 3))
