"""The state source: what the control step flies on, the plant's truth (ODOMETRY) or the EKF's estimate.

With ``[estimation] estimator = "ekf"`` the plant sends sensors (:class:`SensorState`)
and the step flies on the EKF's estimate (:mod:`fcs.estimation`); with ``"truth"`` it flies on the plant's ODOMETRY.
A state of the other kind is refused (not answered; one ERROR STATUSTEXT says why). Until the EKF has its first GPS
fix, and armed until it knows x and h to ``start_sigma_m`` and theta to ``start_sigma_theta_deg``, there is no
estimate to fly on; a GPS fix failing its gate raises ESTIMATE_REJECTED.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from fcs.config import EstimationSettings
from fcs.estimation import Estimate, SensorStep, StateEstimator
from fcs.faults import Fault, Severity
from fcs.step.context import StepContext

__all__ = ["PlantState", "SensorState", "StateSource", "finite_values"]

LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PlantState:
    """One state from the plant: ODOMETRY decoded, with the ACTUATOR_OUTPUT_STATUS of the same step."""

    time_usec: int
    x: np.ndarray  # (6,) [u, w, q, theta, x, z]
    actuator_position: np.ndarray | None  # (2n,) readings, SI, ordered as u; None if not received
    estimate: Estimate | None = None  # set when x is the EKF's estimate (covariance, biases, flags)


@dataclass(frozen=True, eq=False)
class SensorState:
    """One step from a plant with sensors: its sensors and the ACTUATOR_OUTPUT_STATUS of the same step
    (decoded by :mod:`fcs.mavlink.sensor_messages`)."""

    time_usec: int
    sensors: SensorStep
    actuator_position: np.ndarray | None


def finite_values(a: np.ndarray, shape: tuple[int, ...]) -> list[float] | None:
    """The entries of float array ``a`` as floats, or None unless it has ``shape`` and every entry is finite."""
    if a.shape != shape:
        return None
    values = a.tolist()
    return values if all(map(math.isfinite, values)) else None


class StateSource:
    """The truth or the EKF's estimate, the refusal of a state of the other kind, the actuator readings.

    Parameters
    ----------
    context
        The stages' shared state (settings, faults, outbox, armed and started).
    """

    def __init__(self, context: StepContext) -> None:
        self._ctx = context
        config = context.config
        self.kind = "truth" if config.estimation is None else config.estimation.estimator
        self.estimator: StateEstimator | None = None
        if config.estimation is not None and self.kind == "ekf":
            self.estimator = StateEstimator(config.estimation, context.vehicle.gravity_m_per_s2,
                                            period_s=context.dt_s)
        self._refused_kind: str | None = None

    def refuses(self, state: PlantState | SensorState) -> bool:
        """A state of the other kind: refused, with one ERROR STATUSTEXT naming both kinds and the fix."""
        if isinstance(state, SensorState) == (self.estimator is not None):
            return False
        sent = "sensors (HIL_SENSOR)" if isinstance(state, SensorState) else "its true state (ODOMETRY)"
        if self._refused_kind != sent:
            self._refused_kind = sent
            fix = ("run vtol-fcs --estimator ekf" if isinstance(state, SensorState)
                   else "start the plant with --sensors FILE, or run vtol-fcs --estimator truth")
            text = f"state refused: the plant sends {sent} but estimator = {self.kind}: {fix}"
            LOGGER.error("%s", text)
            self._ctx.outbox.text(Severity.ERROR, text)
        return True

    def estimate(self, state: SensorState, t_s: float) -> PlantState | None:
        """The EKF's estimate of a sensor step as a :class:`PlantState` (None until the filter has started)."""
        assert self.estimator is not None
        ctx = self._ctx
        faults = ctx.faults
        try:
            estimate = self.estimator.step(state.sensors)
        except ValueError as exc:
            faults.set(Fault.NONFINITE_GUARDED, f"sensor step refused by the estimator: {exc}", t_s)
            return None
        if estimate is None:
            return None
        settings: EstimationSettings | None = ctx.config.estimation
        if not ctx.started and ctx.armed and settings is not None:
            limit = settings.start_sigma_m ** 2
            if (estimate.covariance[0, 0] > limit or estimate.covariance[1, 1] > limit
                    or estimate.covariance[4, 4] > settings.start_sigma_theta_rad ** 2):
                return None  # the references would start from a state known only to the first fixes' noise
        if estimate.gps_glitch != faults.is_set(Fault.ESTIMATE_REJECTED):
            faults.assign(Fault.ESTIMATE_REJECTED, estimate.gps_glitch,
                          f"GPS fix rejected (test ratio {estimate.gps_test_ratio:.0f})" if estimate.gps_glitch
                          else "GPS fix accepted", t_s)
        return PlantState(state.time_usec, estimate.x, state.actuator_position, estimate)

    def readings(self, state: PlantState | SensorState) -> np.ndarray | None:
        """The state's actuator readings (2n,), None when missing, misshapen or not finite."""
        if state.actuator_position is None:
            return None
        meas = np.asarray(state.actuator_position, dtype=float)
        return None if finite_values(meas, (self._ctx.m,)) is None else meas
