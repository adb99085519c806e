"""The FCS's configuration reader: vehicle files and the FCS settings file (DESIGN §3, architecture §2).

Each file is read once (in ``main``) into frozen dataclasses. Degrees are converted to radians here and
nowhere else. Unknown keys, missing keys, wrong types, out-of-range values and inconsistent shapes are all
rejected with a :class:`ConfigError` that names the file, the key and the reason, e.g.
``configs/x.toml: thruster[1].tilt_min_deg: must be < tilt_max_deg (got 120.0)``.

Thruster indices in error keys are 0-based, in actuator order (the order of the ``[[thruster]]`` tables).
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fcs.arrays import readonly_floats

__all__ = [
    "AllocationSettings",
    "ConfigError",
    "EstimationSettings",
    "ESTIMATORS",
    "FcsConfig",
    "NdiGains",
    "OuterGains",
    "PilotLimits",
    "VehicleConfig",
    "ALLOCATION_METHODS",
    "CA2_JACOBIANS",
    "CA3_WEIGHTINGS",
    "COMPLEMENTARY_FILTERS",
    "PRIORITIES",
    "STRICT_CHANNELS",
    "load_fcs",
    "load_vehicle",
]

ALLOCATION_METHODS: tuple[str, ...] = ("pinv", "ca1", "ca2", "ca3")
CA2_JACOBIANS: tuple[str, ...] = ("analytic", "finite_difference")
CA3_WEIGHTINGS: tuple[str, ...] = ("cartesian", "paper")
ESTIMATORS: tuple[str, ...] = ("truth", "ekf")
COMPLEMENTARY_FILTERS: tuple[str, ...] = ("before_wls", "after_wls")
PRIORITIES: tuple[str, ...] = ("weighted", "strict")
STRICT_CHANNELS: tuple[str, ...] = ("M", "F_Z", "F_X")


class ConfigError(ValueError):
    """A configuration file is unreadable, or a key in it is unknown, missing, mistyped or out of range.

    Parameters
    ----------
    path
        The file, as given to the loader.
    key
        Dotted key, e.g. ``thruster[1].tilt_min_deg``; empty when the file as a whole is at fault.
    reason
        What is wrong, including the offending value where there is one.
    """

    def __init__(self, path: str | Path, key: str, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        where = f"{self.path}: {key}" if key else self.path
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True, eq=False)
class VehicleConfig:
    """The onboard vehicle model: mass properties and the thrusters' positions and limits (SI units).

    Arrays are read-only and ordered as ``u = [T_1..T_n, Gamma_1..Gamma_n]`` (DESIGN §2).
    """

    name: str
    mass_kg: float
    gravity_m_per_s2: float
    inertia_yy_kg_m2: float
    thruster_names: tuple[str, ...]
    position_x_m: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    rate_limit: np.ndarray
    omega_n_rad_per_s: np.ndarray
    zeta: np.ndarray

    @property
    def n_thrusters(self) -> int:
        """Number of thrusters n (the actuator vector has 2n entries)."""
        return len(self.thruster_names)

    def hover_trim(self) -> np.ndarray:
        """Hover trim: every tilt at 90 deg, thrusts the minimum-norm solution of weight and zero moment.

        Solves ``sum T_i = m g`` and ``sum x_i T_i = 0`` (DESIGN §2 with Gamma_i = 90 deg) in the
        least-norm sense; with a single thruster (or all at one x) only the weight equation is used.

        Returns
        -------
        numpy.ndarray
            ``(2n,)`` actuator vector ``[T_1..T_n, Gamma_1..Gamma_n]`` (N, rad).

        Raises
        ------
        ValueError
            If that trim lies outside the thrust or tilt position limits.
        """
        n = self.n_thrusters
        weight_n = self.mass_kg * self.gravity_m_per_s2
        rows = np.vstack([np.ones(n), self.position_x_m])
        rhs = np.array([weight_n, 0.0])
        thrust_n, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
        u = np.concatenate([thrust_n, np.full(n, math.pi / 2.0)])
        if np.any(u < self.u_min - 1e-12) or np.any(u > self.u_max + 1e-12):
            raise ValueError(f"vehicle {self.name!r}: hover trim {u.tolist()} lies outside the position limits")
        return u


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
class PilotLimits:
    """The ``[pilot_limits]`` table; ``*_deg`` keys are converted to ``*_rad`` fields here."""

    airspeed_min_m_per_s: float
    airspeed_max_m_per_s: float
    airspeed_rate_limit_m_per_s2: float
    flight_path_min_rad: float
    flight_path_max_rad: float
    flight_path_rate_limit_rad_per_s: float
    pitch_limit_rad: float
    pitch_rate_limit_rad_per_s: float
    altitude_min_m: float
    altitude_max_m: float
    climb_rate_max_m_per_s: float
    descent_rate_max_m_per_s: float
    x_rate_limit_m_per_s: float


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


_THRUSTER_KEYS = ("name", "position_x_m", "thrust_min_n", "thrust_max_n", "thrust_rate_limit_n_per_s", "tilt_min_deg",
                  "tilt_max_deg", "tilt_rate_limit_deg_per_s", "thrust_omega_n_rad_per_s", "thrust_zeta",
                  "tilt_omega_n_rad_per_s", "tilt_zeta")
_OUTER_KEYS = ("k_h_p_per_s", "k_h_i_per_s2", "k_theta_p_per_s", "k_x_p_per_s", "k_x_i_per_s2")
_PILOT_LIMIT_KEYS = ("airspeed_min_m_per_s", "airspeed_max_m_per_s", "airspeed_rate_limit_m_per_s2",
                     "flight_path_min_deg", "flight_path_max_deg", "flight_path_rate_limit_deg_per_s",
                     "pitch_limit_deg", "pitch_rate_limit_deg_per_s", "altitude_min_m", "altitude_max_m",
                     "climb_rate_max_m_per_s", "descent_rate_max_m_per_s", "x_rate_limit_m_per_s")


class _Table:
    """One TOML table being read: typed getters that name file and key, and a check for unknown keys."""

    def __init__(self, path: str | Path, prefix: str, data: Any, allowed: tuple[str, ...] | None) -> None:
        self.path = path
        self.prefix = prefix
        if not isinstance(data, dict):
            raise ConfigError(path, prefix, f"must be a table (got {type(data).__name__})")
        # None: the keys the loader reads, checked by finish() (tables whose keys other work still adds to)
        self._allowed = allowed
        for name in data if allowed is not None else ():  # unknown keys first, worded as the plant and the ground
            if name not in allowed:
                raise self.error(name, f"unknown key (allowed: {', '.join(sorted(allowed))})")
        self._data: dict[str, Any] = data
        self._read: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.key(name), reason)

    def raw(self, name: str) -> Any:
        if name not in self._data:
            near = difflib.get_close_matches(name, [k for k in self._data if k not in self._read], n=1, cutoff=0.8)
            if near and self._allowed is None:  # a table read lazily: the likely typo is named
                raise self.error(near[0], f"unknown key (did you mean {name!r}?)")
            raise self.error(name, "missing")
        self._read.add(name)
        return self._data[name]

    def number(
        self,
        name: str,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
    ) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"must be a number (got {type(value).__name__} {value!r})")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite (got {value})")
        if gt is not None and not value > gt:
            raise self.error(name, f"must be > {gt} (got {value})")
        if ge is not None and not value >= ge:
            raise self.error(name, f"must be >= {ge} (got {value})")
        if le is not None and not value <= le:
            raise self.error(name, f"must be <= {le} (got {value})")
        return value

    def integer(self, name: str, *, ge: int) -> int:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer (got {type(value).__name__} {value!r})")
        if value < ge:
            raise self.error(name, f"must be >= {ge} (got {value})")
        return value

    def string(self, name: str, *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string (got {type(value).__name__} {value!r})")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)} (got {value!r})")
        if not value.strip():
            raise self.error(name, "must not be empty")
        return value

    def boolean(self, name: str) -> bool:
        value = self.raw(name)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false (got {type(value).__name__} {value!r})")
        return value

    def numbers(self, name: str, *, length: int, gt: float) -> list[float]:
        value = self.raw(name)
        if not isinstance(value, list):
            raise self.error(name, f"must be an array of {length} numbers (got {type(value).__name__})")
        if len(value) != length:
            raise self.error(name, f"must have length {length} (got {len(value)})")
        out: list[float] = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise self.error(name, f"element {i} must be a number (got {type(item).__name__} {item!r})")
            item = float(item)
            if not math.isfinite(item) or not item > gt:
                raise self.error(name, f"element {i} must be finite and > {gt} (got {item})")
            out.append(item)
        return out

    def permutation(self, name: str, items: tuple[str, ...]) -> tuple[str, ...]:
        value = self.raw(name)
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            raise self.error(name, f"must be an array of the strings {', '.join(items)} (got {value!r})")
        if sorted(value) != sorted(items):
            raise self.error(name, f"must list each of {', '.join(items)} once (got {value!r})")
        return tuple(value)

    def less_than(self, low_name: str, low: float, high_name: str, high: float) -> None:
        if not low < high:
            raise self.error(low_name, f"must be < {high_name} (got {low} >= {high})")

    def finish(self) -> None:
        unknown = sorted(set(self._data) - self._read)
        if unknown and self._allowed is None:
            raise self.error(unknown[0], f"unknown key (allowed: {', '.join(sorted(self._read))})")
        if unknown:  # an allowed key the loader did not read: a bug of the loader, not of the file
            raise AssertionError(f"{self.path}: {self.key(unknown[0])} allowed but never read")


def _read_toml(path: str | Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as stream:
            return tomllib.load(stream)
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read file ({exc.strerror or exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"invalid TOML ({exc})") from exc


def load_vehicle(path: str | Path) -> VehicleConfig:
    """Read a vehicle file (``configs/vehicles/*.toml``) into a :class:`VehicleConfig`.

    Parameters
    ----------
    path
        The TOML file: a ``[vehicle]`` table and one ``[[thruster]]`` table per thruster, in actuator order.

    Returns
    -------
    VehicleConfig
        SI units; tilts in rad.

    Raises
    ------
    ConfigError
        Naming the file, the key and the reason, for any unknown, missing, mistyped, out-of-range or
        inconsistent key.
    """
    root = _Table(path, "", _read_toml(path), ("vehicle", "thruster"))
    vehicle = _Table(path, "vehicle", root.raw("vehicle"), ("name", "mass_kg", "gravity_m_per_s2", "inertia_yy_kg_m2"))
    name = vehicle.string("name")
    mass_kg = vehicle.number("mass_kg", gt=0.0)
    gravity = vehicle.number("gravity_m_per_s2", gt=0.0)
    inertia = vehicle.number("inertia_yy_kg_m2", gt=0.0)
    vehicle.finish()

    thrusters = root.raw("thruster")
    if not isinstance(thrusters, list):
        raise root.error("thruster", f"must be an array of tables (got {type(thrusters).__name__})")
    if len(thrusters) < 1:
        raise root.error("thruster", "at least one thruster is required")
    root.finish()

    names: list[str] = []
    position_x_m: list[float] = []
    thrust_min: list[float] = []
    thrust_max: list[float] = []
    thrust_rate: list[float] = []
    tilt_min: list[float] = []
    tilt_max: list[float] = []
    tilt_rate: list[float] = []
    thrust_omega: list[float] = []
    thrust_zeta: list[float] = []
    tilt_omega: list[float] = []
    tilt_zeta: list[float] = []
    for i, data in enumerate(thrusters):
        table = _Table(path, f"thruster[{i}]", data, _THRUSTER_KEYS)
        thruster_name = table.string("name")
        if thruster_name in names:
            raise table.error("name", f"duplicate thruster name {thruster_name!r}")
        names.append(thruster_name)
        position_x_m.append(table.number("position_x_m"))
        t_min = table.number("thrust_min_n", ge=0.0)
        t_max = table.number("thrust_max_n", gt=0.0)
        table.less_than("thrust_min_n", t_min, "thrust_max_n", t_max)
        thrust_min.append(t_min)
        thrust_max.append(t_max)
        thrust_rate.append(table.number("thrust_rate_limit_n_per_s", gt=0.0))
        g_min = table.number("tilt_min_deg", ge=-180.0, le=180.0)
        g_max = table.number("tilt_max_deg", ge=-180.0, le=180.0)
        table.less_than("tilt_min_deg", g_min, "tilt_max_deg", g_max)
        tilt_min.append(math.radians(g_min))
        tilt_max.append(math.radians(g_max))
        tilt_rate.append(math.radians(table.number("tilt_rate_limit_deg_per_s", gt=0.0)))
        thrust_omega.append(table.number("thrust_omega_n_rad_per_s", gt=0.0))
        thrust_zeta.append(table.number("thrust_zeta", gt=0.0))
        tilt_omega.append(table.number("tilt_omega_n_rad_per_s", gt=0.0))
        tilt_zeta.append(table.number("tilt_zeta", gt=0.0))
        table.finish()

    return VehicleConfig(
        name=name,
        mass_kg=mass_kg,
        gravity_m_per_s2=gravity,
        inertia_yy_kg_m2=inertia,
        thruster_names=tuple(names),
        position_x_m=readonly_floats(position_x_m),
        u_min=readonly_floats(thrust_min + tilt_min),
        u_max=readonly_floats(thrust_max + tilt_max),
        rate_limit=readonly_floats(thrust_rate + tilt_rate),
        omega_n_rad_per_s=readonly_floats(thrust_omega + tilt_omega),
        zeta=readonly_floats(thrust_zeta + tilt_zeta),
    )


def _load_allocation(table: _Table) -> AllocationSettings:
    settings = AllocationSettings(
        method=table.string("method", choices=ALLOCATION_METHODS),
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
    )
    table.finish()
    return settings


def _load_pilot_limits(table: _Table) -> PilotLimits:
    airspeed_min = table.number("airspeed_min_m_per_s")
    airspeed_max = table.number("airspeed_max_m_per_s")
    table.less_than("airspeed_min_m_per_s", airspeed_min, "airspeed_max_m_per_s", airspeed_max)
    fp_min = table.number("flight_path_min_deg", ge=-90.0, le=90.0)
    fp_max = table.number("flight_path_max_deg", ge=-90.0, le=90.0)
    table.less_than("flight_path_min_deg", fp_min, "flight_path_max_deg", fp_max)
    altitude_min = table.number("altitude_min_m")
    altitude_max = table.number("altitude_max_m")
    table.less_than("altitude_min_m", altitude_min, "altitude_max_m", altitude_max)
    limits = PilotLimits(
        airspeed_min_m_per_s=airspeed_min,
        airspeed_max_m_per_s=airspeed_max,
        airspeed_rate_limit_m_per_s2=table.number("airspeed_rate_limit_m_per_s2", gt=0.0),
        flight_path_min_rad=math.radians(fp_min),
        flight_path_max_rad=math.radians(fp_max),
        flight_path_rate_limit_rad_per_s=math.radians(table.number("flight_path_rate_limit_deg_per_s", gt=0.0)),
        pitch_limit_rad=math.radians(table.number("pitch_limit_deg", gt=0.0, le=90.0)),
        pitch_rate_limit_rad_per_s=math.radians(table.number("pitch_rate_limit_deg_per_s", gt=0.0)),
        altitude_min_m=altitude_min,
        altitude_max_m=altitude_max,
        climb_rate_max_m_per_s=table.number("climb_rate_max_m_per_s", gt=0.0),
        descent_rate_max_m_per_s=table.number("descent_rate_max_m_per_s", gt=0.0),
        x_rate_limit_m_per_s=table.number("x_rate_limit_m_per_s", gt=0.0),
    )
    table.finish()
    return limits


def _load_estimation(table: _Table) -> EstimationSettings:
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


def load_fcs(path: str | Path) -> FcsConfig:
    """Read the FCS settings file (``configs/fcs.toml``) into an :class:`FcsConfig`.

    Parameters
    ----------
    path
        The TOML file with tables ``[timing]``, ``[allocation]``, ``[ndi]``, ``[outer]``, ``[pilot_limits]``.

    Returns
    -------
    FcsConfig
        SI units; angles in rad.

    Raises
    ------
    ConfigError
        Naming the file, the key and the reason, for any unknown, missing, mistyped or out-of-range key.
    """
    root = _Table(path, "", _read_toml(path), ("timing", "allocation", "ndi", "outer", "pilot_limits", "estimation"))
    timing = _Table(path, "timing", root.raw("timing"), ("control_period_s",))
    control_period_s = timing.number("control_period_s", gt=0.0)
    timing.finish()
    allocation = _load_allocation(_Table(path, "allocation", root.raw("allocation"), None))

    ndi_table = _Table(path, "ndi", root.raw("ndi"), ("k_u_per_s", "k_w_per_s", "k_q_per_s"))
    ndi = NdiGains(
        k_u_per_s=ndi_table.number("k_u_per_s", gt=0.0),
        k_w_per_s=ndi_table.number("k_w_per_s", gt=0.0),
        k_q_per_s=ndi_table.number("k_q_per_s", gt=0.0),
    )
    ndi_table.finish()

    outer_table = _Table(path, "outer", root.raw("outer"), _OUTER_KEYS)
    outer = OuterGains(
        k_h_p_per_s=outer_table.number("k_h_p_per_s", gt=0.0),
        k_h_i_per_s2=outer_table.number("k_h_i_per_s2", ge=0.0),
        k_theta_p_per_s=outer_table.number("k_theta_p_per_s", gt=0.0),
        k_x_p_per_s=outer_table.number("k_x_p_per_s", gt=0.0),
        k_x_i_per_s2=outer_table.number("k_x_i_per_s2", ge=0.0),
    )
    outer_table.finish()

    pilot_limits = _load_pilot_limits(_Table(path, "pilot_limits", root.raw("pilot_limits"), _PILOT_LIMIT_KEYS))
    estimation = (_load_estimation(_Table(path, "estimation", root.raw("estimation"), None))
                  if "estimation" in root._data else None)
    root.finish()
    return FcsConfig(
        control_period_s=control_period_s,
        allocation=allocation,
        ndi=ndi,
        outer=outer,
        pilot_limits=pilot_limits,
        estimation=estimation,
    )
