"""What every allocator shares: per-sample bounds, locks, the final projection, flags and residuals.

An allocator (a built-in such as ``ca2`` or a plug-in, docs/allocators.md) differs from the others only in its
*transformation*, the public hook :meth:`Allocator.propose`: given the demand and this sample's bounds it proposes
an actuator vector. Everything else happens here, once, for every allocator (a plug-in cannot bypass it):

1. the *model position* ``u_model``: the previous command, except that a locked actuator sits at its lock
   value (the FCS locks a failed actuator at its measured position, which may be far from the last command);
2. this sample's bounds around ``u_model`` (eqs 51-54, :mod:`.limits`), a locked actuator fixed
   (``umin = umax = lock``, zero increment);
3. the final projection of the proposal into those bounds (needed by CA1, whose cartesian box is an
   over-approximation of the polar limits, and by pinv, which clips); counted in :attr:`Allocator.projections`
   (locked actuators are set to their lock value first, so only free actuators count);
4. the *command*: the projected proposal, except that a locked actuator's command moves towards its lock
   value (clipped into the position limits) by at most ``rate * dt`` per call and then stays there, so the
   rate guarantee holds for every actuator;
5. flags (position / rate bound per actuator) and ``tau_achieved = g(u_model_new)`` through the onboard model;
6. the one-step attainable set (:mod:`.attainable`): the largest scaling of this sample's demand increment that the
   box of increments can meet through CA2's linearisation at ``u_model``, for every allocator alike.

Guarantee, every call: the command is finite, inside its position limits and within ``rate * dt`` of the
previous command (to 1e-9).
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar, NamedTuple

import numpy as np

from fcs.allocation import effectors, kernels
from fcs.allocation.kernels import BOUND_TOL
from fcs.allocation.priority import channel_order, solve_strict
from fcs.allocation.wls import solve_wls
from fcs.config import AllocationSettings, FcsConfig, VehicleConfig
from fcs.records import record

__all__ = ["AllocationResult", "Allocator", "Proposal", "Sample", "Solved", "BOUND_TOL"]

_LOG = logging.getLogger(__name__)


ABSOLUTE_ZERO_THRUST_N = 1e-9
"""Below this thrust a fan of the absolute source ``polar(B^+ tau_c)`` keeps its model tilt."""

_HOLD_PASSES = 4
"""Strict priority: Newton passes on the first level's residual at most (see Allocator._hold_first_level)."""


def _frozen(array: np.ndarray, dtype: type | None = None) -> np.ndarray:
    out = np.array(array, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


@record
class AllocationResult:
    """One allocation (docs/architecture.md §3). Arrays are read-only copies.

    Attributes
    ----------
    u
        ``(2n,)`` actuator command ``[T_1..T_n, Gamma_1..Gamma_n]`` (N, rad): inside the position limits,
        within ``rate * dt`` of the previous command.
    iterations
        Solver iterations (0 for pinv).
    converged
        False when the solver stopped at ``i_max`` (its answer is feasible and used).
    solver_working_set
        int8, the solver's own W (CA1: over ``[Tx_1..Tx_n, Tz_1..Tz_n]``, otherwise over u; zeros for pinv).
    solver_space
        What ``solver_working_set`` is over: ``"cartesian"`` (CA1, sent as CA_WSETC), ``"actuator"`` (CA2, CA3) or
        ``"none"`` (pinv).
    position_bound
        int8 ``(2n,)``: -1 at the lower position limit, +1 at the upper, 0 otherwise (locked actuators: 0).
    rate_bound
        int8 ``(2n,)``: -1 at ``u_prev - rate*dt``, +1 at ``u_prev + rate*dt``, 0 otherwise or when a
        position bound is flagged (position wins; locked actuators: 0).
    tau_c
        ``(3,)`` demanded ``[F_X, F_Z, M]``.
    tau_achieved
        ``(3,)`` ``g(u)`` through the onboard model at the new model position (locked actuators at their lock).
    projected
        The final projection moved the proposal by more than 1e-9.
    level_iterations
        Strict priority: the iterations spent on each level, in ``strict_order`` (they sum to ``iterations``);
        empty for weighted priority and pinv.
    proposal_valid
        False when the transformation's proposal was misshapen or not finite (the model position was held).
    attainable_scaling
        The largest ``s`` with ``s d_tau`` in this sample's one-step attainable set (``d_tau = tau_c - g(u_model)``,
        :func:`.attainable.largest_scaling`); ``inf`` when ``d_tau = 0``. The demand was attainable when ``s >= 1``.
    tau_linearised
        ``(3,)`` what the linearisation says the command achieves: ``g(u_model) + B (u_model_new - u_model)``
        (``tau_achieved - tau_linearised`` is the linearisation's own error).
    """

    u: np.ndarray
    iterations: int
    converged: bool
    solver_working_set: np.ndarray
    position_bound: np.ndarray
    rate_bound: np.ndarray
    tau_c: np.ndarray
    tau_achieved: np.ndarray
    projected: bool
    solver_space: str = "actuator"
    level_iterations: tuple[int, ...] = ()
    proposal_valid: bool = True
    attainable_scaling: float = math.inf
    tau_linearised: np.ndarray | None = None

    @property
    def attainable(self) -> bool:
        """The demand increment lay inside the one-step attainable set (``attainable_scaling >= 1``)."""
        return self.attainable_scaling >= 1.0

    @property
    def unallocated(self) -> np.ndarray:
        """``(3,)`` the unallocated wrench ``tau_c - tau_achieved`` (N, N, N m)."""
        return self.tau_c - self.tau_achieved


class Sample(NamedTuple):
    """Everything a transformation needs for one allocation (built by :class:`Allocator`).

    Attributes
    ----------
    tau_c
        ``(3,)`` demand ``[F_X, F_Z, M]``.
    u_model
        ``(2n,)`` previous model position (previous command, locked actuators at their lock value).
    du_lower, du_upper
        ``(2n,)`` incremental bounds for this sample (eqs 51-54); zero for locked actuators.
    locked
        ``(2n,)`` bool, actuator is locked.
    lower, upper
        ``(2n,)`` absolute bounds ``u_model + du_lower``, ``u_model + du_upper``.
    any_locked
        Whether any actuator is locked (``locked.any()``).
    effectiveness
        ``(3, 2n)`` ``B = dg/du`` at ``u_model`` (eq 67), locked columns zero.
    d_tau
        ``(3,)`` the demand increment ``tau_c - g(u_model)``.
    """

    tau_c: np.ndarray
    u_model: np.ndarray
    du_lower: np.ndarray
    du_upper: np.ndarray
    locked: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    any_locked: bool
    effectiveness: np.ndarray
    d_tau: np.ndarray


class Proposal(NamedTuple):
    """A transformation's answer: the proposed absolute actuator vector, before the final projection."""

    u: np.ndarray
    iterations: int
    converged: bool
    solver_working_set: np.ndarray
    level_iterations: tuple[int, ...] = ()


class Solved(NamedTuple):
    """One call of :meth:`Allocator._solve`: the solver's answer, weighted or strict."""

    u: np.ndarray
    working_set: np.ndarray
    iterations: int
    converged: bool
    level_iterations: tuple[int, ...]


class Allocator(ABC):
    """Base of every allocator, built-in or plug-in. Use :func:`fcs.allocation.make_allocator` to build one.

    A plug-in subclasses this and implements :meth:`propose` (docs/allocators.md); the class itself is then the
    factory ``(vehicle, fcs_settings) -> Allocator`` its entry point names.

    Parameters
    ----------
    vehicle
        The onboard vehicle model (positions and limits).
    fcs_settings
        The FCS settings: ``control_period_s`` and the ``[allocation]`` table.

    Notes
    -----
    Before the first :meth:`reset` the previous command is every thrust at its minimum and every tilt at
    90 deg (clipped into its limits): fans idle, pointing up.
    To change settings (gamma, weights, method), build a new allocator, :meth:`reset` it to the last command
    and re-apply the locks.
    """

    method: ClassVar[str] = ""
    solver_space: ClassVar[str] = "actuator"
    """What the solver's working set is over (:attr:`AllocationResult.solver_space`)."""

    def __init__(self, vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
        self._vehicle = vehicle
        self._n = vehicle.n_thrusters
        self._x_m = np.array(vehicle.position_x_m, dtype=float)
        self._u_min = np.array(vehicle.u_min, dtype=float)
        self._u_max = np.array(vehicle.u_max, dtype=float)
        self._rate = np.array(vehicle.rate_limit, dtype=float)
        self._dt_s = float(fcs_settings.control_period_s)
        self._step = self._rate * self._dt_s
        self._settings: AllocationSettings = fcs_settings.allocation
        n = self._n
        self._wv = np.diag(np.array(self._settings.wv, dtype=float))
        self._strict_order = channel_order(self._settings.strict_order)
        self._wu = np.diag(np.concatenate([np.full(n, self._settings.wu_thrust), np.full(n, self._settings.wu_tilt)]))
        self._wv_diagonal = np.array(self._settings.wv, dtype=float)
        self._wu_diagonal = np.ascontiguousarray(np.diagonal(self._wu))
        self._kernels = kernels.load()
        self._b = effectors.extended_thrust_matrix(self._x_m)
        self._b_pinv = np.linalg.pinv(self._b)
        self._lock = np.full(2 * n, np.nan)
        self._lock_command = np.full(2 * n, np.nan)
        self.projections = 0
        """Number of calls in which the final projection moved the proposal (> 1e-9)."""
        idle = np.concatenate([self._u_min[:n], np.full(n, math.pi / 2.0)])
        self._u_cmd = np.clip(idle, self._u_min, self._u_max)
        self._strict_starts: dict[str, tuple[tuple[tuple[np.ndarray, np.ndarray], ...], bool]] = {}
        self._reset_warm_start()
        self._one_call = self._one_call_kernel()
        """The built-in's whole allocation in one compiled call (:mod:`.fused`), or None: the steps below."""

    # ------------------------------------------------------------------ public API

    @property
    def n_actuators(self) -> int:
        """``2n``."""
        return 2 * self._n

    @property
    def u_previous(self) -> np.ndarray:
        """A copy of the previous command (what the next call's rate limits are measured from)."""
        return self._u_cmd.copy()

    @property
    def u_model(self) -> np.ndarray:
        """A copy of the model position: the previous command with locked actuators at their lock value."""
        return np.where(np.isnan(self._lock), self._u_cmd, self._lock)

    @property
    def locks(self) -> np.ndarray:
        """A copy of the lock values, NaN where unlocked."""
        return self._lock.copy()

    def reset(self, u0: np.ndarray) -> None:
        """Start from ``u0`` (the last actuator command): clipped into the position limits; clears the warm start.

        Locks are kept (a failure outlives a reset).

        Raises
        ------
        ValueError
            If ``u0`` has the wrong shape or is not finite (nothing is changed then).
        """
        u = np.asarray(u0, dtype=float)
        if u.shape != (2 * self._n,):
            raise ValueError(f"reset: u0 must have shape ({2 * self._n},) (got {u.shape})")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"reset: u0 must be finite (got {u.tolist()})")
        self._u_cmd = np.clip(u, self._u_min, self._u_max)
        self._strict_starts = {}
        self._reset_warm_start()

    def set_locked(self, index: int, value_si: float | None, command_si: float | None = None) -> None:
        """Lock actuator ``index`` (0..2n-1, ordered as u) at ``value_si``; ``None`` unlocks it.

        From the next :meth:`allocate` on, the actuator's model position is ``value_si`` and the solver keeps
        it fixed there; its command ramps towards ``command_si`` (default ``value_si``; clipped into the position
        limits) at the rate limit and then stays on it. A fan OFF: its thrust locked at 0 and its tilt locked
        where it is. A different ``command_si`` is how the FCS probes a failed actuator for recovery without
        telling the model it moved.

        Raises
        ------
        ValueError
            If ``index`` is out of range or not an integer, or ``value_si`` is not finite (nothing changes).
        """
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise ValueError(f"set_locked: index must be an integer (got {index!r})")
        if not 0 <= int(index) < 2 * self._n:
            raise ValueError(f"set_locked: index must be in 0..{2 * self._n - 1} (got {index})")
        if value_si is None:
            self._lock[int(index)] = np.nan
            self._lock_command[int(index)] = np.nan
            return
        value = float(value_si)
        command = value if command_si is None else float(command_si)
        if not (math.isfinite(value) and math.isfinite(command)):
            raise ValueError(f"set_locked: value and command must be finite (got {value_si!r}, {command_si!r})")
        self._lock[int(index)] = value
        self._lock_command[int(index)] = command

    def allocate(self, tau_c: np.ndarray) -> AllocationResult:
        """Allocate the demand ``tau_c = [F_X, F_Z, M]`` for one control period.

        Raises
        ------
        ValueError
            If ``tau_c`` is not a finite ``(3,)`` vector (nothing changes then).
        """
        demand = np.array(tau_c, dtype=float)  # a copy: the result's tau_c
        if demand.shape != (3,):
            raise ValueError(f"allocate: tau_c must have shape (3,) (got {demand.shape})")
        f_x, f_z, moment = demand.tolist()
        if not (math.isfinite(f_x) and math.isfinite(f_z) and math.isfinite(moment)):
            raise ValueError(f"allocate: tau_c must be finite (got {demand.tolist()})")

        if self._one_call is not None:
            result = self._allocate_in_one_call(demand)
            if result is not None:
                return result
        k = self._kernels
        m = 2 * self._n
        bounds, locked, effectiveness, taus = self._sample_arrays()
        any_locked, scaling = k["prepare_kernel"](self._u_cmd, self._lock, self._u_min, self._u_max, self._step,
                                                  self._x_m, demand, bounds, locked, effectiveness, taus)  # eqs 51-54, 67
        u_model, du_lower, du_upper, lower, upper = bounds
        tau_model, d_tau = taus
        sample = Sample(demand, u_model, du_lower, du_upper, locked, lower, upper, any_locked, effectiveness, d_tau)

        proposal = self.propose(sample)
        proposed = np.asarray(proposal.u, dtype=float)
        new_model = np.empty(m)
        if proposed.shape == (m,):
            code = k["project_kernel"](np.ascontiguousarray(proposed), u_model, lower, upper, locked, new_model)
        else:
            code = 2
            k["project_kernel"](u_model, u_model, lower, upper, locked, new_model)
        if code == 2:
            _LOG.warning("%s: non-finite or misshapen proposal %s; holding the model position", self.method, proposed)
        if self._settings.priority == "strict" and self.solver_space != "none":  # a solver's priorities
            new_model = np.ascontiguousarray(self._hold_first_level(new_model, sample), dtype=float)

        floats, flags = self._result_arrays()
        k["settle_kernel"](new_model, self._u_cmd, locked, any_locked, self._lock_command, self._u_min, self._u_max,
                           self._step, self._x_m, u_model, effectiveness, tau_model, floats, flags)
        levels = proposal.level_iterations
        return self._settled(demand, floats, flags, code, scaling, int(proposal.iterations), bool(proposal.converged),
                             _frozen(proposal.solver_working_set, np.int8),
                             tuple(int(i) for i in levels) if levels else ())

    def _settled(self, demand: np.ndarray, floats: np.ndarray, flags: np.ndarray, code: int, scaling: float,
                 iterations: int, converged: bool, working_set: np.ndarray,
                 level_iterations: tuple[int, ...]) -> AllocationResult:
        """The allocation from settle's arrays (the command, tau_achieved, tau_linearised; the bound flags) and the
        projection's code (0 inside, 1 moved, 2 not finite: the model position held); the command becomes the
        previous one. Both paths end here (``working_set`` read-only)."""
        m = 2 * self._n
        if code != 0:  # a locked actuator is not the transformation's to move
            self.projections += 1
        floats.setflags(write=False)  # before the views: each view of a read-only array is read-only
        flags.setflags(write=False)
        demand.setflags(write=False)
        command = floats[:m]
        self._u_cmd = command
        position_bound, rate_bound = flags
        return AllocationResult(
            u=command,
            iterations=iterations,
            converged=converged,
            solver_working_set=working_set,
            position_bound=position_bound,
            rate_bound=rate_bound,
            tau_c=demand,
            tau_achieved=floats[m:m + 3],
            projected=code != 0,
            solver_space=self.solver_space,
            level_iterations=level_iterations,
            proposal_valid=code != 2,
            attainable_scaling=float(scaling),
            tau_linearised=floats[m + 3:],
        )

    # ------------------------------------------------------------------ one compiled call (the built-ins)

    def _sample_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the prepare kernel fills: the bounds ``(5, 2n)``, ``locked``, ``G_u`` ``(3, 2n)`` and the wrenches
        ``(2, 3)`` (new arrays: the steps hand them to the transformation in its :class:`Sample`; the one call keeps
        a set as its scratch)."""
        m = 2 * self._n
        return np.empty((5, m)), np.empty(m, dtype=bool), np.empty((3, m)), np.empty((2, 3))

    def own_state_problem(self, vehicle: VehicleConfig) -> str | None:
        """What a subclass broke of this class's state for ``vehicle`` (a plug-in's own attribute named like one
        of ours, e.g. ``self._n``), or None: checked once by :func:`fcs.allocation.make_allocator` after a build."""
        n, own_n = vehicle.n_thrusters, getattr(self, "_n", None)  # None: a subclass that skipped our __init__
        if not (isinstance(own_n, int) and own_n == n):
            return f"_n is {own_n!r} where the vehicle has {n} thrusters"
        for name in ("_u_min", "_u_max", "_step", "_u_cmd", "_lock", "_lock_command"):
            value = getattr(self, name, None)
            if not (isinstance(value, np.ndarray) and value.shape == (2 * n,)):
                return f"{name} is not this class's {2 * n}-vector ({type(value).__name__})"
        return None

    def _result_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """What the settle kernel fills: the command, ``tau_achieved`` and ``tau_linearised`` ``(2n + 6,)``, and the
        bound flags ``(2, 2n)`` (position, rate): new arrays each allocation, the result's own (:meth:`_settled`)."""
        m = 2 * self._n
        return np.empty(m + 6), np.empty((2, m), dtype=np.int8)

    def _one_call_kernel(self) -> Any:
        """The compiled kernel that runs this allocator's whole allocation in one call (:mod:`.fused`), or None (the
        default: a plug-in, a setting the kernel does not cover, interpreted kernels)."""
        return None

    def _own_built_in_class(self) -> bool:
        """Whether this allocator is an instance of a built-in's own class (``_ONE_CALL`` set in that class, in this
        package): a subclass, a plug-in's above all, may change any step, so it takes the steps, flag or not."""
        cls = type(self)
        return bool(cls.__dict__.get("_ONE_CALL")) and cls.__module__.startswith("fcs.allocation.")

    def _allocate_in_one_call(self, demand: np.ndarray) -> AllocationResult | None:
        """:meth:`allocate` by :attr:`_one_call`, or None when this sample needs the steps of :meth:`allocate`
        (nothing changed then)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ for the transformations

    def _hold_first_level(self, u: np.ndarray, sample: Sample) -> np.ndarray:
        """Strict priority: one Newton step on the first level's residual through the nonlinear model.

        The levels are solved on a linear(ised) model; through ``g`` the first channel then misses its target by the
        step's second-order term (up to ~1e-4 N m for a full tilt-rate step), or by more when the iteration budget ran
        out before the level was solved. The minimum-norm change of the controls that can move the right way
        (not on the bound they would move against) that cancels ``tau_c_1 - g_1(u)`` to first order, shortened to
        stay inside the bounds, brings it to ~1e-10 (or as far as the bounds allow) and moves the lower levels by a
        second-order amount; a pass that a bound stops is followed by another over the controls still free (up to
        :data:`_HOLD_PASSES`). Nothing happens when the level is met already (1e-12) or cannot move; a pass is
        taken only if it reduces the residual.
        """
        row = self._strict_order[0]
        lower, upper = sample.lower, sample.upper
        error = float(sample.tau_c[row] - effectors.tau(u, self._x_m)[row])
        for _ in range(_HOLD_PASSES):  # a pass stopped by a bound frees the next pass to use the other controls
            if abs(error) <= 1e-12:
                break
            gradient = effectors.tau_jacobian(u, self._x_m)[row]
            direction = gradient * error  # the way each control would move
            can_move = np.where(direction > 0, u < upper - BOUND_TOL, u > lower + BOUND_TOL) & ~sample.locked
            gradient = np.where(can_move, gradient, 0.0)
            norm2 = float(gradient @ gradient)
            if norm2 <= 1e-18:
                break
            step = gradient * (error / norm2)
            room = np.where(step > 0, upper - u, np.where(step < 0, lower - u, np.inf))
            with np.errstate(divide="ignore", invalid="ignore"):
                ratios = np.where(step != 0, room / step, np.inf)
            candidate = np.minimum(np.maximum(u + min(1.0, float(np.min(ratios))) * step, lower), upper)
            new_error = float(sample.tau_c[row] - effectors.tau(candidate, self._x_m)[row])
            if abs(new_error) >= abs(error):
                break
            u, error = candidate, new_error
        return u

    @abstractmethod
    def propose(self, sample: Sample) -> Proposal:
        """The hook an allocator implements: propose an absolute ``(2n,)`` actuator vector for ``sample``.

        :meth:`allocate` then projects it into this sample's bounds (counted and flagged), holds locked actuators,
        applies the rate limit to the command and computes the flags and ``tau_achieved``: whatever this returns,
        the command keeps the limit guarantee. A misshapen or non-finite ``Proposal.u`` holds the model position
        (the FCS then treats the allocator as faulty, docs/allocators.md).
        """

    def _reset_warm_start(self) -> None:
        """Forget the solver's warm start (called by ``__init__`` and :meth:`reset`)."""

    def _solve(
        self,
        effectiveness: np.ndarray,
        demand: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        *,
        wv: np.ndarray,
        wu: np.ndarray,
        u_pref: np.ndarray,
        u0: np.ndarray,
        W0: np.ndarray,
        i_max: int,
        memory: str = "",
    ) -> Solved:
        """The one solve of every allocator: ``[allocation] priority`` picks the formulation.

        ``"weighted"``: eq 55/70, ``min ||Wu (u - u_pref)||^2 + gamma ||wv (effectiveness u - demand)||^2``.
        ``"strict"``: the rows of ``effectiveness`` and ``demand`` are the channels ``[F_X, F_Z, M]``, solved level
        by level in ``strict_order`` (:func:`.priority.solve_strict`), ``wv`` unused.
        Both over ``lower <= u <= upper`` with the warm start ``(u0, W0)`` and at most ``i_max`` iterations; strict
        priority warm-starts each of its calls where the same call (``memory`` names the solve) ended last sample,
        ``(u0, W0)`` the first time after a reset.
        """
        if self._settings.priority == "strict":
            starts, met = self._strict_starts.get(memory) or (((u0, W0),) * (len(self._strict_order) + 1), True)
            strict = solve_strict(effectiveness, demand, lower, upper, order=self._strict_order, Wu=wu, u_pref=u_pref,
                                  starts=starts, i_max=i_max, all_first=met)
            self._strict_starts[memory] = (strict.starts, strict.met)
            return Solved(strict.u, strict.working_set, strict.iterations, strict.converged, strict.level_iterations)
        result = solve_wls(effectiveness, demand, lower, upper, Wv=wv, Wu=wu, u_pref=u_pref,
                           gamma=self._settings.gamma, u0=u0, W0=W0, i_max=i_max)
        return Solved(np.asarray(result.u, dtype=float), np.asarray(result.working_set, dtype=np.int8),
                      int(result.iterations), bool(result.converged), ())

    def _unconstrained_cartesian(self, tau_c: np.ndarray, sample: Sample) -> np.ndarray:
        """Minimum-norm cartesian controls meeting ``tau_c`` with the locked fans held (eq 28 with locks).

        Without locks this is ``B^+ tau_c`` (eqs 28-29). A fan whose thrust is locked keeps its model position
        (its contribution is subtracted from the demand); a fan whose tilt only is locked contributes along
        that tilt (one unknown, its thrust); free fans contribute ``[Tx_i, Tz_i]``.

        Returns
        -------
        numpy.ndarray
            ``(2n,)`` ``[Tx_1..Tx_n, Tz_1..Tz_n]``.
        """
        if not sample.any_locked:
            return self._b_pinv @ tau_c  # eq 28
        n = self._n
        b = self._b
        model_cartesian = effectors.polar_to_cartesian(sample.u_model)
        thrust_locked = sample.locked[:n]
        tilt_locked = sample.locked[n:] & ~thrust_locked
        free = ~thrust_locked & ~tilt_locked
        tilt = sample.u_model[n:]
        columns = []
        for i in np.flatnonzero(free):
            columns.append(b[:, i])
            columns.append(b[:, n + i])
        for i in np.flatnonzero(tilt_locked):
            columns.append(b[:, i] * math.cos(tilt[i]) + b[:, n + i] * math.sin(tilt[i]))
        fixed = np.concatenate([thrust_locked, thrust_locked])
        residual = tau_c - b[:, fixed] @ model_cartesian[fixed]
        out = np.where(fixed, model_cartesian, 0.0)
        if columns:
            solution = effectors.minimum_norm_solution(np.column_stack(columns), residual)
            k = 0
            for i in np.flatnonzero(free):
                out[i], out[n + i] = solution[k], solution[k + 1]
                k += 2
            for i in np.flatnonzero(tilt_locked):
                out[i], out[n + i] = solution[k] * math.cos(tilt[i]), solution[k] * math.sin(tilt[i])
                k += 1
        return out

    def _unconstrained_polar(self, tau_c: np.ndarray, sample: Sample) -> np.ndarray:
        """``polar(B^+ tau_c)`` with locks (§4.6's absolute source, eqs 28-31): meets ``tau_c`` exactly via g.

        Zero-thrust fans keep their model tilt; a tilt-locked fan keeps its tilt and may get a signed thrust;
        locked entries equal the model position.
        """
        n = self._n
        cartesian = self._unconstrained_cartesian(tau_c, sample)
        polar = effectors.cartesian_to_polar_unchecked(cartesian, n, sample.u_model[n:], ABSOLUTE_ZERO_THRUST_N)
        if not sample.any_locked:
            return polar
        tilt_locked = sample.locked[n:] & ~sample.locked[:n]
        for i in np.flatnonzero(tilt_locked):
            g = sample.u_model[n + i]
            polar[i] = cartesian[i] * math.cos(g) + cartesian[n + i] * math.sin(g)
            polar[n + i] = g
        return np.where(sample.locked, sample.u_model, polar)

