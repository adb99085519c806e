"""The FCS settings file (``configs/fcs.toml``): its schema, its frozen settings and its one reader.

::

    [timing]          control_period_s
    [allocation]      method, gamma, i_max, wv_fx_fz_m, wu_thrust, wu_tilt, complementary_gain, ca2_jacobian,
                      incremental_line_search, ca3_weighting, complementary_filter, priority, strict_order,
                      fallback (optional, default "ca2")
    [ndi]             k_u_per_s, k_w_per_s, k_q_per_s
    [outer]           k_h_p_per_s, k_h_i_per_s2, k_theta_p_per_s, k_x_p_per_s, k_x_i_per_s2
    [pilot_limits]    plumbing.pilot_limits.PILOT_LIMIT_KEYS (the setpoint ranges that become ``LIM_*``)
    [estimation]      optional: the estimator and the EKF's noise model (:class:`EstimationSettings`)

:func:`load_fcs_settings` reads it once into a frozen :class:`FcsConfig`: SI units, ``*_deg*`` keys converted to
``*_rad*`` fields here and nowhere else. Unknown, missing, mistyped and out-of-range keys raise
:class:`~plumbing.tables.ConfigError` naming the file, the key and the reason
(``configs/x.toml: allocation.i_max: must be >= 1 (got -3)``).

These are settings, not a model: the FCS builds its controller and allocator from them (``fcs.config.load_fcs``),
and the ground station runs the same reader on the ``--fcs-config`` it passes to the FCS, so a bad key in any
table is refused before any process starts, worded as the FCS words it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plumbing.methods import BUILT_IN_NAMES, METHOD_NAMES
from plumbing.pilot_limits import PILOT_LIMIT_KEYS, PilotLimits, read_pilot_limits
from plumbing.arrays import readonly_floats
from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.tables import Table, read_toml

__all__ = [
    "AllocationSettings",
    "EstimationSettings",
    "ESTIMATORS",
    "FcsConfig",
    "NdiGains",
    "OuterGains",
    "CA2_JACOBIANS",
    "CA3_WEIGHTINGS",
    "COMPLEMENTARY_FILTERS",
    "PRIORITIES",
    "STRICT_CHANNELS",
    "load_fcs_settings",
]

CA2_JACOBIANS: tuple[str, ...] = ("analytic", "finite_difference")
CA3_WEIGHTINGS: tuple[str, ...] = ("cartesian", "paper")
ESTIMATORS: tuple[str, ...] = ("truth", "ekf")
COMPLEMENTARY_FILTERS: tuple[str, ...] = ("before_wls", "after_wls")
PRIORITIES: tuple[str, ...] = ("weighted", "strict")
STRICT_CHANNELS: tuple[str, ...] = ("M", "F_Z", "F_X")


@dataclass(frozen=True, eq=False)
class AllocationSettings:
    """The ``[allocation]`` table (Table 4 of the paper and the allocator choice).

    ``wv`` is the Wv diagonal ordered as ``tau = [F_X, F_Z, M]`` (key ``wv_fx_fz_m``), read-only.
    ``incremental_line_search`` damps CA2/CA3's increment (not in the paper; docs/decisions/allocators.md
    ALL-3; False here = the paper, configs/fcs.toml sets it);
    ``ca3_weighting`` says how Wv weights CA3's polar rows (see ``fcs.allocation.ca3``);
    ``complementary_filter`` where CA2/CA3's §4.6 drift correction sits (see ``fcs.allocation.ca2``);
    ``priority`` is ``"weighted"`` (the paper's Wv) or ``"strict"`` (sequential levels in ``strict_order``, a
    permutation of ``("M", "F_Z", "F_X")``; see ``fcs.allocation.priority``).
    ``fallback`` is the built-in the FCS switches to when the allocator flying raises or proposes non-finite values
    in flight (fault ALLOCATOR_FAULT, docs/allocators.md); optional key, default ``"ca2"``.
    """

    method: str
    gamma: float
    i_max: int
    wv: np.ndarray
    wu_thrust: float
    wu_tilt: float
    complementary_gain: float
    ca2_jacobian: str
    incremental_line_search: bool = False
    ca3_weighting: str = "cartesian"
    complementary_filter: str = "before_wls"
    priority: str = "weighted"
    strict_order: tuple[str, ...] = STRICT_CHANNELS
    fallback: str = "ca2"


@dataclass(frozen=True)
class NdiGains:
    """The ``[ndi]`` table: inner-loop gains on y = [u, w, q] (Table 2)."""

    k_u_per_s: float
    k_w_per_s: float
    k_q_per_s: float


@dataclass(frozen=True)
class OuterGains:
    """The ``[outer]`` table: outer-loop gains (section 2.2.3, Table 2)."""

    k_h_p_per_s: float
    k_h_i_per_s2: float
    k_theta_p_per_s: float
    k_x_p_per_s: float
    k_x_i_per_s2: float


@dataclass(frozen=True)
class EstimationSettings:
    """The ``[estimation]`` table: which state source the FCS flies on and the EKF's noise model
    (``fcs.estimation``; 1-sigma values, ``*_deg*`` keys converted to ``*_rad*`` fields here)."""

    estimator: str                                      # "truth" (plant ODOMETRY) | "ekf" (HIL_SENSOR / HIL_GPS)
    accel_noise_m_per_s2: float                         # white noise per 10 ms sample
    accel_model_error_m_per_s2: float                   # specific force change within a step the trapezoid misses
    accel_bias_sigma_m_per_s2: float                    # initial bias uncertainty
    accel_bias_random_walk_m_per_s2_per_sqrt_s: float
    gyro_noise_rad_per_s: float
    gyro_bias_sigma_rad_per_s: float
    gyro_bias_random_walk_rad_per_s_per_sqrt_s: float
    theta_initial_sigma_rad: float                      # pitch uncertainty when the filter starts (level start)
    baro_noise_m: float
    baro_lag_s: float
    gps_position_noise_horizontal_m: float
    gps_position_noise_vertical_m: float
    gps_velocity_noise_m_per_s: float
    gps_max_latency_s: float                            # how far back a fix may be fused (buffer and replay)
    start_sigma_m: float                                # control starts once x and h are known this well
    start_sigma_theta_rad: float                        # ... and theta this well
    baro_gate_chi2: float                               # innovation gates (normalised innovation squared)
    gps_gate_chi2: float
    effectiveness_threshold: float                      # WRONG below this thrust effectiveness (fcs.effectiveness)
    effectiveness_hold_s: float                         # ... for this long
    effectiveness_walk_per_sqrt_s: float                # random walk of the effectiveness filter
    probe_trigger: float                                # probe co-located fans when their mean falls below this
    probe_amplitude_n: float                            # zero-sum probe thrust amplitude
    probe_slot_s: float                                 # duration of one probe pattern


@dataclass(frozen=True)
class FcsConfig:
    """The FCS settings file (``configs/fcs.toml``); ``estimation`` is None when it has no [estimation] table
    (the FCS then flies on the plant's true state only)."""

    control_period_s: float
    allocation: AllocationSettings
    ndi: NdiGains
    outer: OuterGains
    pilot_limits: PilotLimits
    estimation: EstimationSettings | None = None


_OUTER_KEYS = ("k_h_p_per_s", "k_h_i_per_s2", "k_theta_p_per_s", "k_x_p_per_s", "k_x_i_per_s2")


def _load_allocation(table: Table) -> AllocationSettings:
    settings = AllocationSettings(
        method=table.string("method", choices=METHOD_NAMES),
        gamma=table.number("gamma", gt=0.0),
        i_max=table.integer("i_max", ge=1),
        wv=readonly_floats(table.numbers("wv_fx_fz_m", length=3, gt=0.0)),
        wu_thrust=table.number("wu_thrust", gt=0.0),
        wu_tilt=table.number("wu_tilt", gt=0.0),
        complementary_gain=table.number("complementary_gain", ge=0.0, le=1.0),
        ca2_jacobian=table.string("ca2_jacobian", choices=CA2_JACOBIANS),
        incremental_line_search=table.boolean("incremental_line_search"),
        ca3_weighting=table.string("ca3_weighting", choices=CA3_WEIGHTINGS),
        complementary_filter=table.string("complementary_filter", choices=COMPLEMENTARY_FILTERS),
        priority=table.string("priority", choices=PRIORITIES),
        strict_order=table.permutation("strict_order", STRICT_CHANNELS),
        fallback=(table.string("fallback", choices=BUILT_IN_NAMES)
                  if table.has("fallback") else "ca2"),
    )
    table.finish()
    return settings


def _load_estimation(table: Table) -> EstimationSettings:
    def rad(name: str) -> float:
        return math.radians(table.number(name, ge=0.0))

    settings = EstimationSettings(
        estimator=table.string("estimator", choices=ESTIMATORS),
        accel_noise_m_per_s2=table.number("accel_noise_m_per_s2", gt=0.0),
        accel_model_error_m_per_s2=table.number("accel_model_error_m_per_s2", ge=0.0),
        accel_bias_sigma_m_per_s2=table.number("accel_bias_sigma_m_per_s2", gt=0.0),
        accel_bias_random_walk_m_per_s2_per_sqrt_s=table.number("accel_bias_random_walk_m_per_s2_per_sqrt_s", ge=0.0),
        gyro_noise_rad_per_s=math.radians(table.number("gyro_noise_deg_per_s", gt=0.0)),
        gyro_bias_sigma_rad_per_s=math.radians(table.number("gyro_bias_sigma_deg_per_s", gt=0.0)),
        gyro_bias_random_walk_rad_per_s_per_sqrt_s=rad("gyro_bias_random_walk_deg_per_s_per_sqrt_s"),
        theta_initial_sigma_rad=math.radians(table.number("theta_initial_sigma_deg", gt=0.0)),
        baro_noise_m=table.number("baro_noise_m", gt=0.0),
        baro_lag_s=table.number("baro_lag_s", ge=0.0),
        gps_position_noise_horizontal_m=table.number("gps_position_noise_horizontal_m", gt=0.0),
        gps_position_noise_vertical_m=table.number("gps_position_noise_vertical_m", gt=0.0),
        gps_velocity_noise_m_per_s=table.number("gps_velocity_noise_m_per_s", gt=0.0),
        gps_max_latency_s=table.number("gps_max_latency_s", gt=0.0, le=2.0),
        start_sigma_m=table.number("start_sigma_m", gt=0.0),
        start_sigma_theta_rad=math.radians(table.number("start_sigma_theta_deg", gt=0.0)),
        baro_gate_chi2=table.number("baro_gate_chi2", gt=0.0),
        gps_gate_chi2=table.number("gps_gate_chi2", gt=0.0),
        effectiveness_threshold=table.number("effectiveness_threshold", gt=0.0, le=1.0),
        effectiveness_hold_s=table.number("effectiveness_hold_s", ge=0.0),
        effectiveness_walk_per_sqrt_s=table.number("effectiveness_walk_per_sqrt_s", ge=0.0),
        probe_trigger=table.number("probe_trigger", gt=0.0, le=1.0),
        probe_amplitude_n=table.number("probe_amplitude_n", ge=0.0),
        probe_slot_s=table.number("probe_slot_s", gt=0.0),
    )
    table.finish()
    return settings


def load_fcs_settings(path: str | Path) -> FcsConfig:
    """Read the FCS settings file (``configs/fcs.toml``) into an :class:`FcsConfig`.

    Parameters
    ----------
    path
        The TOML file (schema in the module docstring).

    Returns
    -------
    FcsConfig
        SI units; angles in rad.

    Raises
    ------
    ConfigError
        Naming the file, the key and the reason, for any unknown, missing, mistyped or out-of-range key.
    """
    root = Table(path, "", read_toml(path), ("timing", "allocation", "ndi", "outer", "pilot_limits", "estimation"))
    timing = Table(path, "timing", root.raw("timing"), ("control_period_s",))
    control_period_s = timing.number("control_period_s", gt=0.0)
    if control_period_s != CONTROL_PERIOD_S:  # the plant, its sensors and the wire step by the one period
        raise timing.error("control_period_s", f"must be {CONTROL_PERIOD_S:g} (the stack's 100 Hz: the plant steps "
                                               f"and stamps its states by it; got {control_period_s:g})")
    timing.finish()
    allocation = _load_allocation(Table(path, "allocation", root.raw("allocation"), None))

    ndi_table = Table(path, "ndi", root.raw("ndi"), ("k_u_per_s", "k_w_per_s", "k_q_per_s"))
    ndi = NdiGains(
        k_u_per_s=ndi_table.number("k_u_per_s", gt=0.0),
        k_w_per_s=ndi_table.number("k_w_per_s", gt=0.0),
        k_q_per_s=ndi_table.number("k_q_per_s", gt=0.0),
    )
    ndi_table.finish()

    outer_table = Table(path, "outer", root.raw("outer"), _OUTER_KEYS)
    outer = OuterGains(
        k_h_p_per_s=outer_table.number("k_h_p_per_s", gt=0.0),
        k_h_i_per_s2=outer_table.number("k_h_i_per_s2", ge=0.0),
        k_theta_p_per_s=outer_table.number("k_theta_p_per_s", gt=0.0),
        k_x_p_per_s=outer_table.number("k_x_p_per_s", gt=0.0),
        k_x_i_per_s2=outer_table.number("k_x_i_per_s2", ge=0.0),
    )
    outer_table.finish()

    pilot_limits = read_pilot_limits(Table(path, "pilot_limits", root.raw("pilot_limits"), PILOT_LIMIT_KEYS))
    estimation = (_load_estimation(Table(path, "estimation", root.raw("estimation"), None))
                  if root.has("estimation") else None)
    root.finish()
    return FcsConfig(control_period_s=control_period_s, allocation=allocation, ndi=ndi, outer=outer,
                     pilot_limits=pilot_limits, estimation=estimation)
