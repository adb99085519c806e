"""The FCS's EKF (fcs.estimation): a hand-derived predict + update, and against the plant's truth in hover.

The hover runs use the plant (sitl.plant) and its sensors (sitl.sensors) in-process with a small PD loop on the
truth (pitch and altitude) and a gentle excitation, so the estimator sees motion in every channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from fcs.config import EstimationSettings, load_fcs
from plumbing.tables import ConfigError
from fcs.estimation import SensorStep, StateEstimator
from plumbing.sensor_values import GpsFix, ImuSample

REPO = Path(__file__).resolve().parents[2]
G = 9.81
NEES_LOW, NEES_HIGH = 1.24, 14.45  # two-sided 95 % chi-square(6)


def test_one_predict_and_one_baro_update_match_a_hand_derivation(estimation: EstimationSettings) -> None:
    dt, tau = 0.01, estimation.baro_lag_s
    s0 = np.array([0.0, 100.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # x, h, u, w, theta, b_ax, b_az, b_g
    p0 = np.diag([0.25, 0.04, 0.01, 0.01, 1e-4, 1e-4, 1e-4, 1e-6])
    imu = ImuSample(0.5, -G, 0.0)  # 0.5 m/s^2 forward, level, not pitching: the same at both ends of the step
    estimator = StateEstimator(estimation, G)
    estimator.initialise(0, imu, 100.0, s0, p0)
    estimate = estimator.step(SensorStep(10_000, imu, 100.02))
    assert estimate is not None

    # Heun: k1 = s'(s0) = [u, 0, 0.5, 0, 0, ...]; k2 at s0 + dt k1 (u = 1.005) = [1.005, 0, 0.5, 0, 0, ...]
    s_pred = np.array([0.005 * (1.0 + 1.005), 100.0, 1.005, 0.0, 0.0, 0.0, 0.0, 0.0])
    # A = d s'/d s at theta = q = w = 0, u = 1 (rows x, h, u, w, theta; columns x, h, u, w, theta, b_ax, b_az, b_g)
    a = np.zeros((8, 8))
    a[0, 2] = 1.0                  # x' = u cos + w sin
    a[1, 3], a[1, 4] = -1.0, 1.0   # h' = u sin - w cos: d/dw = -1, d/dtheta = u
    a[2, 4], a[2, 5] = -G, -1.0    # u' = f_x - b_ax - g sin - q w
    a[3, 6], a[3, 7] = -1.0, -1.0  # w' = f_z - b_az + g cos + (omega - b_g) u: d/db_g = -u
    a[4, 7] = -1.0                 # theta' = omega - b_g
    f = np.eye(8) + dt * a + 0.5 * dt * dt * a @ a
    q = np.zeros(8)
    q[2] = q[3] = (estimation.accel_noise_m_per_s2 ** 2 + estimation.accel_model_error_m_per_s2 ** 2) * dt * dt
    q[4] = (estimation.gyro_noise_rad_per_s * dt) ** 2
    q[5] = q[6] = estimation.accel_bias_random_walk_m_per_s2_per_sqrt_s ** 2 * dt
    q[7] = estimation.gyro_bias_random_walk_rad_per_s_per_sqrt_s ** 2 * dt
    p_pred = f @ p0 @ f.T + np.diag(q)
    # baro: z = h - tau (u sin theta - w cos theta); H = [0, 1, 0, tau, -tau u, 0, 0, 0] at theta = 0
    h_row = np.array([0.0, 1.0, 0.0, tau, -tau * 1.005, 0.0, 0.0, 0.0])
    r = estimation.baro_noise_m ** 2
    gain = p_pred @ h_row / (h_row @ p_pred @ h_row + r)
    s_post = s_pred + gain * (100.02 - 100.0)
    joseph = np.eye(8) - np.outer(gain, h_row)
    p_post = joseph @ p_pred @ joseph.T + r * np.outer(gain, gain)

    expected_x = [s_post[2], s_post[3], 0.0 - s_post[7], s_post[4], s_post[0], -s_post[1]]  # [u, w, q, theta, x, z]
    np.testing.assert_allclose(estimate.x, expected_x, rtol=0.0, atol=1e-12)
    idx = [0, 1, 2, 3, 4]
    np.testing.assert_allclose(estimate.covariance[:5, :5], p_post[np.ix_(idx, idx)], rtol=1e-10, atol=1e-15)
    assert estimate.covariance[5, 5] == pytest.approx(p_post[7, 7] + estimation.gyro_noise_rad_per_s ** 2, rel=1e-12)
    np.testing.assert_allclose(estimate.covariance[5, :5], -p_post[7, idx], rtol=1e-10, atol=1e-18)
    assert s_post[1] > 100.0 and p_post[1, 1] < p_pred[1, 1]  # the update pulled h up and shrank its variance


@dataclass
class HoverRun:
    errors: np.ndarray      # (N, 6) estimate - truth over [x, h, u, w, theta, q]
    nees: np.ndarray        # (N,)
    estimator: StateEstimator
    first_estimate_step: int
    final_glitch: bool


def _fly_hover(estimation: EstimationSettings, seconds: float, seed: int,
               gps_offset: tuple[float, float] | None = None) -> HoverRun:
    """Paper vehicle hovering under a PD loop on the truth; the estimator fed from the plant's sensors."""
    from sitl.config import load_vehicle
    from sitl.plant import Plant, hover_trim
    from plumbing.plant_files import load_sensors
    from sitl.sensors import SensorSuite

    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "paper.toml")
    _, trim = hover_trim(vehicle)
    plant = Plant(vehicle)
    suite = SensorSuite(load_sensors(REPO / "configs" / "plant" / "sensors_default.toml").with_seed(seed),
                        vehicle.gravity_m_per_s2)
    estimator = StateEstimator(estimation, vehicle.gravity_m_per_s2)
    errors, nees, first = [], [], -1
    estimate = None
    for k in range(int(round(seconds * 100))):
        t = k * 0.01
        if gps_offset is not None and abs(t - gps_offset[0]) < 1e-9:
            suite.inject_gps(4, gps_offset[1])
        truth = plant.state
        frame = suite.sample(k, truth, plant.state_derivative())
        fixes = () if frame.gps is None else (GpsFix(frame.gps.time_usec, frame.gps.north_m, frame.gps.altitude_m,
                                                     frame.gps.v_north_m_per_s, frame.gps.v_down_m_per_s),)
        estimate = estimator.step(SensorStep(frame.time_usec, ImuSample(frame.imu.f_x_m_per_s2, frame.imu.f_z_m_per_s2,
                                                                        frame.imu.q_rad_per_s),
                                             frame.baro.altitude_m, fixes))
        if estimate is not None:
            first = k if first < 0 else first
            u, w, q, theta, x, z = truth
            e = estimate.x
            d = np.array([e[4] - x, -e[5] + z, e[0] - u, e[1] - w, e[3] - theta, e[2] - q])
            errors.append(d)
            nees.append(float(d @ np.linalg.solve(estimate.covariance, d)))
        u, w, q, theta, x, z = truth
        h_dot = u * math.sin(theta) - w * math.cos(theta)
        differential = -4.0 * theta - 4.0 * q + 0.05 * math.sin(2 * math.pi * 0.5 * t)
        common = 0.5 * (-(-z - 1000.0) - 1.5 * h_dot) + 0.3 * math.sin(2 * math.pi * 0.2 * t)
        command = trim.copy()
        command[0] += common + differential
        command[1] += common - differential
        plant.step(command)
    return HoverRun(np.array(errors), np.array(nees), estimator, first,
                    estimate is not None and estimate.gps_glitch)


@pytest.fixture(scope="module")
def hover(estimation: EstimationSettings) -> HoverRun:
    return _fly_hover(estimation, 60.0, seed=1)


def test_hover_60_s_tracks_the_truth_within_the_issue_numbers(hover: HoverRun) -> None:
    rms = np.sqrt(np.mean(hover.errors ** 2, axis=0))
    assert rms[0] <= 0.3 and rms[1] <= 0.2           # x, h (m)
    assert rms[2] <= 0.05 and rms[3] <= 0.05         # u, w (m/s)
    assert math.degrees(rms[4]) <= 0.15              # theta (deg)
    inside = np.mean((hover.nees >= NEES_LOW) & (hover.nees <= NEES_HIGH))
    assert inside >= 0.9, f"NEES inside its bounds on {inside:.1%} of the steps"
    assert hover.estimator.counters.rejected == 0


def test_filter_starts_at_the_first_fix_and_replays_the_latency(hover: HoverRun) -> None:
    # the first fix is valid at t = 0 and arrives 100 ms later: no estimate before step 10, one from then on
    assert hover.first_estimate_step == 10
    counters = hover.estimator.counters
    assert counters.gps_accepted == 599 and counters.gps_too_old == 0
    assert counters.replayed_steps == 10 * 599  # every fix replays the 10 steps since its validity


def test_a_50_m_gps_jump_is_rejected_flagged_and_not_followed(estimation: EstimationSettings) -> None:
    run = _fly_hover(estimation, 8.0, seed=2, gps_offset=(4.0, 50.0))
    assert run.final_glitch
    counters = run.estimator.counters
    assert counters.gps_rejected == 40 and counters.gps_accepted == 39  # fixes sent from 4 s on (valid 3.9 s) are off
    assert np.max(np.abs(run.errors[:, 0])) < 0.5  # x never followed the jump


def test_fixes_older_than_the_buffer_are_dropped(estimation: EstimationSettings) -> None:
    run = _fly_hover(replace(estimation, gps_max_latency_s=0.05), 0.5, seed=1)
    assert run.first_estimate_step == -1 and run.estimator.counters.gps_too_old == 4


def test_bad_samples_are_refused_and_change_nothing(estimation: EstimationSettings) -> None:
    estimator = StateEstimator(estimation, G)
    imu = ImuSample(0.0, -G, 0.0)
    estimator.step(SensorStep(0, imu, 100.0))
    with pytest.raises(ValueError, match="non-finite"):
        estimator.step(SensorStep(10_000, ImuSample(math.nan, -G, 0.0), 100.0))
    with pytest.raises(ValueError, match="does not advance"):
        estimator.step(SensorStep(0, imu, 100.0))
    estimate = estimator.step(SensorStep(10_000, imu, 100.0, (GpsFix(0, 1.0, 100.0, 0.0, 0.0),)))
    assert estimate is not None and estimate.x[4] == pytest.approx(1.0, abs=0.01)


def test_estimation_table_errors_name_file_key_and_reason(tmp_path: Path) -> None:
    text = (REPO / "configs" / "fcs.toml").read_text()
    cases = [(text.replace('estimator = "truth"', 'estimator = "kalman"'), "estimation.estimator", "one of"),
             (text.replace("baro_noise_m = 0.1", "baro_noise_m = 0.0"), "estimation.baro_noise_m", "> 0"),
             (text.replace("gps_gate_chi2 = 30.0", "gps_gate = 30.0"), "estimation.gps_gate_chi2", "missing")]
    for body, key, reason in cases:
        path = tmp_path / "fcs.toml"
        path.write_text(body)
        with pytest.raises(ConfigError) as info:
            load_fcs(path)
        assert info.value.key == key and reason in info.value.reason
    without = tmp_path / "no_estimation.toml"
    without.write_text(text.split("[estimation]")[0])
    assert load_fcs(without).estimation is None


def test_the_fcs_refuses_a_plant_of_the_other_kind_and_says_what_to_change() -> None:
    from fcs.app import FlightControlApp, PlantState
    from fcs.config import load_vehicle
    from fcs.step.state_source import SensorState
    from fcs.mavlink.telemetry import StatusText

    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "paper.toml")
    config = load_fcs(REPO / "configs" / "fcs.toml")
    truth_state = PlantState(0, np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1000.0]), vehicle.hover_trim())
    sensor_state = SensorState(0, SensorStep(0, ImuSample(0.0, -G, 0.0), 1000.0), vehicle.hover_trim())
    for estimator, wrong, fix in (("ekf", truth_state, "--sensors"), ("truth", sensor_state, "--estimator ekf")):
        app = FlightControlApp(vehicle, config, armed=True, estimator=estimator)
        assert app.step(wrong, 0.0) is None and app.step(wrong, 0.01) is None  # never answered
        texts = [m.text for m in app.drain_ground_messages() if isinstance(m, StatusText) and "refused" in m.text]
        assert len(texts) == 1 and fix in texts[0] and f"estimator = {estimator}" in texts[0]
    ekf = FlightControlApp(vehicle, config, armed=True, estimator="ekf")
    out = ekf.step(sensor_state, 0.0)  # no GPS fix yet: the readings are held, no state telemetry
    assert out is not None and out.record.state is None
    np.testing.assert_allclose(out.command_u, vehicle.hover_trim())
    with pytest.raises(ValueError, match="needs an \\[estimation\\] table"):
        FlightControlApp(vehicle, replace(config, estimation=None), estimator="ekf")


def test_the_filter_starts_at_a_fix_that_comes_after_earlier_sensor_steps(estimation: EstimationSettings) -> None:
    # real time: the FCS may hear sensor steps from before the first fix's own step
    estimator = StateEstimator(estimation, G)
    imu = ImuSample(0.0, -G, 0.0)
    for k in range(5):
        assert estimator.step(SensorStep(k * 10_000, imu, 100.0)) is None
    estimate = None
    for k in range(5, 12):
        fixes = (GpsFix(20_000, 3.0, 100.0, 0.0, 0.0),) if k == 11 else ()
        estimate = estimator.step(SensorStep(k * 10_000, imu, 100.0, fixes))
    assert estimate is not None and estimate.time_usec == 110_000 and estimate.x[4] == pytest.approx(3.0, abs=0.01)
    assert estimator.counters.replayed_steps == 9  # from the fix's step (20 ms) to the present (110 ms)


@pytest.mark.parametrize("period_s", [0.01, 0.005, 0.02])
def test_a_fix_as_late_as_the_latency_allows_is_fused_at_any_control_period(
        estimation: EstimationSettings, period_s: float) -> None:
    """The replay buffer holds ``gps_max_latency_s`` of the FCS's own steps (its period, not 10 ms): a fix valid
    that long ago is fused at its step and the steps after it replayed; one a step older than the buffer is
    counted too old."""
    latency_steps = round(estimation.gps_max_latency_s / period_s)
    step_usec = round(period_s * 1e6)
    imu = ImuSample(0.0, -G, 0.0)
    s0 = np.array([0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    p0 = np.diag([0.25, 0.04, 0.01, 0.01, 1e-4, 1e-4, 1e-4, 1e-6])
    estimator = StateEstimator(estimation, G, period_s=period_s)
    estimator.initialise(0, imu, 100.0, s0, p0)
    last = 3 * latency_steps
    for k in range(1, last):
        estimator.step(SensorStep(k * step_usec, imu, 100.0))
    valid_k = last - latency_steps
    fix = GpsFix(valid_k * step_usec, 0.0, 100.0, 0.0, 0.0)
    estimator.step(SensorStep(last * step_usec, imu, 100.0, (fix,)))
    assert (estimator.counters.gps_accepted, estimator.counters.gps_too_old) == (1, 0)
    assert estimator.counters.replayed_steps == latency_steps
    old = GpsFix((valid_k - 3) * step_usec, 0.0, 100.0, 0.0, 0.0)  # past the buffer's 2 spare steps
    estimator.step(SensorStep((last + 1) * step_usec, imu, 100.0, (old,)))
    assert estimator.counters.gps_too_old == 1
