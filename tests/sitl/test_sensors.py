"""The plant's sensor models (sitl.sensors) and the sensor messages of a step (sitl.step_messages.step_messages)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plumbing.plant_files import PlantConfigError, SensorConfig, load_sensors
from sitl.config import PlantVehicle
from sitl.failure_requests import FailureQueue, FailureRequest, FailureRequestError, make_failure_request
from sitl.failures import FailureKind
from sitl.loops import LoopSettings
from plumbing.dialect import mavlink2
from sitl.plant import Plant
from sitl.step_messages import step_messages
from plumbing.sensor_values import EARTH_RADIUS_M, GPS_ORIGIN_LAT_DEG
from sitl.sensors import SensorSuite, isa_pressure_pa, specific_force
from tests.sitl.peer import normalise
from tests.sitl.inprocess import FakeClock, ScriptedTransport, run_in_process

REPO = Path(__file__).resolve().parents[2]
DEFAULT = REPO / "configs" / "plant" / "sensors_default.toml"
G = 9.81


@pytest.fixture(scope="module")
def config() -> SensorConfig:
    return load_sensors(DEFAULT)


def _quiet(config: SensorConfig) -> SensorConfig:
    """The default file with every noise and bias zero (exact values)."""
    from dataclasses import replace

    return replace(config,
                   accelerometer=replace(config.accelerometer, noise_m_per_s2=0.0, initial_bias_max_m_per_s2=0.0,
                                         bias_random_walk_m_per_s2_per_sqrt_s=0.0),
                   gyro=replace(config.gyro, noise_rad_per_s=0.0, initial_bias_max_rad_per_s=0.0,
                                bias_random_walk_rad_per_s_per_sqrt_s=0.0),
                   barometer=replace(config.barometer, noise_m=0.0),
                   gps=replace(config.gps, position_noise_horizontal_m=0.0, position_noise_vertical_m=0.0,
                               velocity_noise_m_per_s=0.0))


def test_default_file_is_no_kinder_than_consumer_grade(config: SensorConfig) -> None:
    assert config.accelerometer.noise_m_per_s2 >= 0.025
    assert config.accelerometer.initial_bias_max_m_per_s2 >= 0.02
    assert config.accelerometer.bias_random_walk_m_per_s2_per_sqrt_s >= 1e-4
    assert config.gyro.noise_rad_per_s >= math.radians(0.05) - 1e-15
    assert config.gyro.initial_bias_max_rad_per_s >= math.radians(0.05) - 1e-15
    assert config.barometer.noise_m >= 0.1 and config.barometer.lag_s >= 0.05
    assert config.gps.rate_hz == 10.0 and config.gps.latency_steps * 0.01 >= 0.1 - 1e-12
    assert config.gps.position_noise_horizontal_m >= 0.5 and config.gps.position_noise_vertical_m >= 0.8
    assert config.gps.velocity_noise_m_per_s >= 0.05


def test_specific_force_at_hover_is_minus_g_along_body_z(paper_vehicle: PlantVehicle) -> None:
    plant = Plant(paper_vehicle)  # trimmed hover
    f_x, f_z = specific_force(plant.state, plant.state_derivative(), paper_vehicle.gravity_m_per_s2)
    assert f_x == pytest.approx(0.0, abs=1e-12)
    assert f_z == pytest.approx(-paper_vehicle.gravity_m_per_s2, abs=1e-12)


def test_specific_force_in_a_pitched_turning_manoeuvre_is_the_thrust_over_mass(paper_vehicle: PlantVehicle) -> None:
    # pitched 12 deg, pitching at 0.3 rad/s, flying 6 m/s forward and 1 m/s down, tilts away from vertical
    state = np.array([6.0, 1.0, 0.3, math.radians(12.0), 3.0, -1000.0])
    u = np.array([4.0, 3.0, math.radians(60.0), math.radians(75.0)])
    plant = Plant(paper_vehicle, initial_state=state, initial_u=u)
    f_x, f_z = specific_force(plant.state, plant.state_derivative(), G)
    forces = plant.forces()  # F_X = sum T cos G, F_Z = -sum T sin G (architecture.md §0), independently of eqs (6)-(7)
    expected_x = (4.0 * math.cos(math.radians(60.0)) + 3.0 * math.cos(math.radians(75.0))) / 1.0
    expected_z = -(4.0 * math.sin(math.radians(60.0)) + 3.0 * math.sin(math.radians(75.0))) / 1.0
    assert forces[0] == pytest.approx(expected_x) and forces[1] == pytest.approx(expected_z)
    assert f_x == pytest.approx(expected_x, abs=1e-12)
    assert f_z == pytest.approx(expected_z, abs=1e-12)
    # the gravity and Coriolis terms were really removed: the raw body accelerations differ by several m/s^2
    derivative = plant.state_derivative()
    assert abs(derivative[0] - expected_x) > 1.0 and abs(derivative[1] - expected_z) > 1.0


def test_noise_bias_and_walk_have_the_configured_statistics(config: SensorConfig) -> None:
    suite = SensorSuite(config, G)
    bias_a = suite.accel_bias_m_per_s2.copy()
    bias_g = suite.gyro_bias_rad_per_s
    assert np.all(np.abs(bias_a) <= config.accelerometer.initial_bias_max_m_per_s2)
    assert abs(bias_g) <= config.gyro.initial_bias_max_rad_per_s
    state = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1000.0])
    derivative = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # free fall: f = -g_body = (0, -g)
    frames = [suite.sample(k, state, derivative) for k in range(6000)]
    f_x = np.array([f.imu.f_x_m_per_s2 for f in frames])
    gyro = np.array([f.imu.q_rad_per_s for f in frames])
    baro = np.array([f.baro.altitude_m for f in frames])
    assert np.std(f_x) == pytest.approx(config.accelerometer.noise_m_per_s2, rel=0.05)
    assert np.mean(f_x) == pytest.approx(bias_a[0], abs=0.003)
    assert np.std(gyro) == pytest.approx(config.gyro.noise_rad_per_s, rel=0.05)
    assert np.std(baro) == pytest.approx(config.barometer.noise_m, rel=0.05)
    assert np.mean(baro) == pytest.approx(1000.0, abs=0.01)
    assert frames[0].baro.pressure_pa == pytest.approx(isa_pressure_pa(frames[0].baro.altitude_m))
    assert isa_pressure_pa(0.0) == 101325.0 and isa_pressure_pa(1000.0) == pytest.approx(89874.6, abs=1.0)
    # 60 s of random walk at 1e-4 m/s^2/sqrt(s): the bias moved, by a few sigma at most
    walk = suite.accel_bias_m_per_s2 - bias_a
    assert np.all(np.abs(walk) < 5 * 1e-4 * math.sqrt(60.0)) and np.all(walk != 0.0)


def test_gps_fix_is_sent_after_its_latency_with_the_time_it_is_valid_for(config: SensorConfig) -> None:
    suite = SensorSuite(_quiet(config), G)
    sent = {}
    for k in range(60):
        state = np.array([2.0, 0.5, 0.0, math.radians(10.0), 0.02 * k, -1000.0 - 0.01 * k])
        frame = suite.sample(k, state, np.zeros(6))
        if frame.gps is not None:
            sent[k] = frame.gps
    assert sorted(sent) == [10, 20, 30, 40, 50]  # 10 Hz, 100 ms (10 steps) late
    for k, fix in sent.items():
        valid = k - 10
        assert fix.time_usec == valid * 10_000
        assert fix.north_m == pytest.approx(0.02 * valid) and fix.altitude_m == pytest.approx(1000.0 + 0.01 * valid)
        theta = math.radians(10.0)
        assert fix.v_north_m_per_s == pytest.approx(2.0 * math.cos(theta) + 0.5 * math.sin(theta))
        assert fix.v_down_m_per_s == pytest.approx(0.5 * math.cos(theta) - 2.0 * math.sin(theta))


def test_baro_lags_a_steady_climb_by_its_time_constant(config: SensorConfig) -> None:
    suite = SensorSuite(_quiet(config), G)
    out = [suite.sample(k, np.array([0, 0, 0, 0, 0, -1000.0 - 0.04 * k]), np.zeros(6)).baro.altitude_m
           for k in range(200)]  # climbing at 4 m/s
    # y' = (h - y) / tau: after the transient the baro reads the altitude of tau = 50 ms earlier
    assert out[-1] == pytest.approx(1000.0 + 0.04 * 199 - 4.0 * config.barometer.lag_s, abs=1e-9)
    # and the transient from a standing start is the lag's: y = h - v tau (1 - exp(-t / tau)) at t = 50 ms
    assert out[5] == pytest.approx(1000.0 + 0.2 - 4.0 * 0.05 * (1.0 - math.exp(-1.0)), abs=1e-9)


def test_same_seed_same_readings_other_seed_other_noise(config: SensorConfig) -> None:
    state = np.array([1.0, 0.0, 0.1, 0.05, 0.0, -1000.0])

    def run(cfg: SensorConfig) -> list[tuple[float, ...]]:
        suite = SensorSuite(cfg, G)
        out = []
        for k in range(50):
            f = suite.sample(k, state, np.zeros(6))
            out.append((f.imu.f_x_m_per_s2, f.imu.f_z_m_per_s2, f.imu.q_rad_per_s, f.baro.altitude_m,
                        math.nan if f.gps is None else f.gps.north_m))
        return out

    assert run(config) == run(config)
    other = run(config.with_seed(config.seed + 1))
    assert all(a[0] != b[0] for a, b in zip(run(config), other))


def test_gps_failure_offsets_every_fix_and_ok_clears(config: SensorConfig) -> None:
    suite = SensorSuite(_quiet(config), G)
    state = np.array([0.0, 0.0, 0.0, 0.0, 5.0, -1000.0])
    fixes = []
    for k in range(41):
        if k == 15:
            suite.inject_gps(4, 50.0)
        if k == 35:
            suite.inject_gps(0, 0.0)
        frame = suite.sample(k, state, np.zeros(6))
        if frame.gps is not None:
            fixes.append((k, frame.gps.north_m))
    assert fixes == [(10, 5.0), (20, 55.0), (30, 55.0), (40, 5.0)]
    with pytest.raises(ValueError):
        suite.inject_gps(2, 0.0)


def test_gps_failure_requests_need_sensors_and_a_sane_offset(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = paper_vehicle.u_min, paper_vehicle.u_max
    gps = mavlink2.FAILURE_UNIT_SENSOR_GPS
    assert make_failure_request(gps, 4, 0, 50.0, 2.0, u_min, u_max, True) == FailureRequest(
        "gps", FailureKind.WRONG, 0, 50.0, 2_000_000)
    assert make_failure_request(gps, 0, 1, 9.0, math.nan, u_min, u_max, True).factor == 0.0
    for params, available, result in [((gps, 4, 0, 50.0, 0.0), False, mavlink2.MAV_RESULT_UNSUPPORTED),
                                      ((gps, 2, 0, 0.0, 0.0), True, mavlink2.MAV_RESULT_UNSUPPORTED),
                                      ((gps, 4, 2, 5.0, 0.0), True, mavlink2.MAV_RESULT_DENIED),
                                      ((gps, 4, 0, math.inf, 0.0), True, mavlink2.MAV_RESULT_DENIED)]:
        with pytest.raises(FailureRequestError) as info:
            make_failure_request(*params, u_min, u_max, available)
        assert info.value.result == result, params


def test_config_errors_name_the_file_the_key_and_the_reason(tmp_path: Path) -> None:
    text = DEFAULT.read_text()
    cases = [
        (text.replace("noise_m = 0.1", "noise_m = -0.1"), "barometer.noise_m", ">= 0"),
        (text.replace("rate_hz = 10.0", "rate_hz = 7.0"), "gps.rate_hz", "divide"),
        (text.replace("seed = 1 ", "seed = 1.5 "), "sensors.seed", "integer"),
        (text.replace("lag_s = 0.05", "lag_ms = 50"), "barometer.lag_ms", "unknown"),
        (text.replace("latency_steps = 10", ""), "gps.latency_steps", "missing"),
    ]
    for body, key, reason in cases:
        path = tmp_path / "s.toml"
        path.write_text(body)
        with pytest.raises(PlantConfigError) as info:
            load_sensors(path)
        assert info.value.key == key and reason in info.value.reason and str(path) in str(info.value)


def test_step_messages_order_and_content(config: SensorConfig, paper_vehicle: PlantVehicle) -> None:
    suite = SensorSuite(_quiet(config), G)
    state = np.array([1.0, 0.2, 0.05, 0.1, 12.5, -1000.0])
    frames = [suite.sample(k, state, np.zeros(6)) for k in range(11)]
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=25)
    position = np.array([4.9, 4.9, 1.5, 1.5])
    plain = step_messages(mav, 2, 90_000, state, position, frames[9])
    assert [m.get_type() for m in plain] == ["ACTUATOR_OUTPUT_STATUS", "HIL_SENSOR"]
    with_fix = step_messages(mav, 2, 100_000, state, position, frames[10])
    assert [m.get_type() for m in with_fix] == ["ACTUATOR_OUTPUT_STATUS", "HIL_GPS", "HIL_SENSOR"]
    parser = mavlink2.MAVLink(None)
    decoded = parser.parse_buffer(b"".join(m.pack(mav) for m in with_fix))
    gps, sensor = decoded[1], decoded[2]
    assert gps.time_usec == 0 and sensor.time_usec == 100_000
    north = math.radians(gps.lat * 1e-7 - GPS_ORIGIN_LAT_DEG) * EARTH_RADIUS_M
    assert north == pytest.approx(12.5, abs=0.01) and gps.alt == 1_000_000
    assert sensor.zacc == pytest.approx(-0.05 * 1.0 - G * math.cos(0.1), abs=1e-5)  # w' = 0: f_z = -q u - g cos
    assert sensor.ygyro == pytest.approx(0.05, abs=1e-7)
    assert sensor.pressure_alt == pytest.approx(1000.0, abs=1e-3)
    assert sensor.abs_pressure == pytest.approx(isa_pressure_pa(1000.0) / 100.0, rel=1e-6)
    assert sensor.fields_updated & mavlink2.HIL_SENSOR_UPDATED_XACC
    odometry = step_messages(mav, 2, 0, state, position, None)
    assert [m.get_type() for m in odometry] == ["ACTUATOR_OUTPUT_STATUS", "ODOMETRY"]


class _SensorPeer(ScriptedTransport):
    """Answers each HIL_SENSOR (the message that completes a step) and records the step's message types."""

    def __init__(self, clock: FakeClock, controls: list[float]) -> None:
        super().__init__(clock, controls)
        self.types: list[str] = []

    def send(self, data: bytes) -> None:
        for message in self._fcs.parse_buffer(data) or []:
            self.types.append(message.get_type())
            if message.get_type() == "HIL_SENSOR":
                answer = mavlink2.MAVLink_hil_actuator_controls_message(message.time_usec, self._controls, 128, 1)
                self.inbox.append(answer.pack(self._fcs))


def test_lockstep_with_sensors_sends_hil_sensor_last_and_no_odometry(paper_vehicle: PlantVehicle,
                                                                      trim_u: np.ndarray, config: SensorConfig) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    clock = FakeClock()
    peer = _SensorPeer(clock, list(normalise(trim_u, u_min, u_max)))
    queue = FailureQueue()
    queue.push(FailureRequest("gps", FailureKind.WRONG, 0, 50.0, 150_000))
    suite = SensorSuite(config, paper_vehicle.gravity_m_per_s2)
    run_in_process(paper_vehicle, peer, clock, LoopSettings(u_min, u_max, trim_u.copy(), duration_s=0.3), queue=queue,
                   sensors=suite, gps_available=True)
    assert "ODOMETRY" not in peer.types
    assert peer.types.count("HIL_SENSOR") == 30 and peer.types.count("HIL_GPS") == 2  # fixes at 0.1 and 0.2 s
    steps = " ".join(peer.types).split("HIL_SENSOR")
    assert all(chunk.split()[0] == "ACTUATOR_OUTPUT_STATUS" for chunk in steps[:-1])
    assert suite.gps_offset_north_m == 50.0


def test_cli_refuses_a_seed_without_sensors_and_a_bad_sensor_file(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from plumbing.exits import EXIT_USAGE
    from sitl.cli import main

    assert main(["--seed", "3", "--duration", "0"]) == EXIT_USAGE
    assert "--seed needs --sensors" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT.read_text().replace("noise_m_per_s2 = 0.025", "noise_m_per_s2 = \"loud\""))
    assert main(["--sensors", str(bad), "--duration", "0"]) == EXIT_USAGE
    assert "accelerometer.noise_m_per_s2: must be a number" in capsys.readouterr().err
