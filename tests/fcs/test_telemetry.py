"""Ground telemetry of the allocation: CA_WSET / CA_WRATE for every method, CA_WSETC (CA1's cartesian working set);
every message the FCS sends framed by its codec from values, byte-identical to pymavlink, signed and unsigned."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

from pathlib import Path

import numpy as np
import pytest

from fcs.allocation import make_allocator
from fcs.app import FlightControlApp
from fcs.config import load_fcs, load_vehicle
from fcs.control_step import PlantState
from fcs.estimation import Estimate
from plumbing.dialect import ParamValue, mavlink2
from fcs.mavlink.telemetry import (
    MSG_ATTITUDE,
    MSG_HEARTBEAT,
    CommandAck,
    PlantCommand,
    StatusText,
    StepRecord,
    TelemetryEncoder,
    TelemetryRates,
    odometry_covariances,
    pack_level_iterations,
    pack_working_set,
)
from plumbing.wire import Codec

ROOT = Path(__file__).resolve().parents[2]
FCS = load_fcs(ROOT / "configs" / "fcs.toml")


def _named_ints(method: str, vehicle_file: str, demand: list[float], settings: object = FCS) -> tuple[dict[str, int], object]:
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / vehicle_file)
    allocator = make_allocator(method, vehicle, settings)
    allocator.reset(vehicle.hover_trim())
    for _ in range(100):
        result = allocator.allocate(np.array(demand))
    record = StepRecord(t_s=1.0, state_time_usec=1_000_000, state=None, control=None, allocation=result,
                        command_u=result.u, armed=True, mode=0, faults=0)
    encoder = TelemetryEncoder(vehicle.u_min, vehicle.u_max)
    messages = [cls(*values) for cls, values in encoder.step(record, TelemetryRates(), 0, 0, plant_reachable=True)]
    named = {m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00"): m.value
             for m in messages if m.get_type() == "NAMED_VALUE_INT"}
    return named, result


@pytest.mark.parametrize("vehicle_file", ["paper.toml", "six_fan.toml"])
def test_ca1_sends_its_cartesian_working_set_as_ca_wsetc(vehicle_file: str) -> None:
    demand = [0.0, -13.0, 0.0] if vehicle_file == "paper.toml" else [0.0, -23.0, 0.0]  # beyond the thrust
    named, result = _named_ints("ca1", vehicle_file, demand)
    n = result.u.size // 2
    w = np.asarray(result.solver_working_set)
    assert result.solver_space == "cartesian"
    assert np.all(w[n:] == 1)  # every Tz on its upper box bound: the paper's T_z,f / T_z,r max (Table 5, ACM 1)
    expected = sum((0b01 if v > 0 else 0b10) << (2 * i) for i, v in enumerate(w) if v != 0)
    assert named["CA_WSETC"] == expected == pack_working_set(w, np.zeros_like(w))[0]
    assert named["CA_WSET"] == pack_working_set(result.position_bound, result.rate_bound)[0]


@pytest.mark.parametrize("method", ["pinv", "ca2", "ca3"])
def test_other_methods_send_no_ca_wsetc(method: str) -> None:
    named, result = _named_ints(method, "paper.toml", [0.0, -13.0, 0.0])
    assert "CA_WSETC" not in named
    assert {"CA_ITER", "CA_WSET", "CA_WRATE", "CA_CONV", "FAULTS"} <= set(named)
    assert result.solver_space == ("none" if method == "pinv" else "actuator")


@pytest.mark.parametrize("method", ["ca1", "ca2", "ca3"])
def test_strict_priority_sends_the_iterations_per_level(method: str) -> None:
    strict = dataclasses.replace(FCS, allocation=dataclasses.replace(FCS.allocation, priority="strict"))
    named, result = _named_ints(method, "paper.toml", [1.0, -13.0, 0.3], strict)
    levels = result.level_iterations
    assert len(levels) == 3 and sum(levels) == result.iterations == named["CA_ITER"]
    assert named["CA_ITERL"] == levels[0] | levels[1] << 8 | levels[2] << 16 == pack_level_iterations(levels)
    weighted, _ = _named_ints(method, "paper.toml", [1.0, -13.0, 0.3])
    assert "CA_ITERL" not in weighted


# ---------------------------------------------------------------------- every message sent, against pymavlink


def _flown_records(method: str) -> list[StepRecord]:
    """Records of a few real control steps from hover (armed), the last one with an EKF estimate attached."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    app = FlightControlApp(vehicle, FCS, method=method, armed=True)
    records = []
    for k in range(3):
        state = PlantState(10_000 * k, np.array([0.1, -0.2, 0.01, 0.05 * k, 1.0, -10.0]), vehicle.hover_trim())
        out = app.step(state, 0.01 * k)
        assert out is not None
        records.append(out.record)
    covariance = np.diag([1.0, 2.0, 0.1, 0.2, 0.01, 0.02]) + 0.001
    estimate = Estimate(time_usec=20_000, x=records[-1].state, covariance=covariance, bias=np.zeros(3),
                        specific_force=np.zeros(2), gps_glitch=True, gps_test_ratio=0.5, baro_test_ratio=2.0e7,
                        innovations_rejected=3)
    return records + [dataclasses.replace(records[-1], estimate=estimate, faults=0x80000001)]


def _everything_sent(method: str) -> list[tuple[type, tuple]]:
    """Every kind of message the FCS sends, from the encoders the link uses (ground and simulation link)."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    encoder = TelemetryEncoder(vehicle.u_min, vehicle.u_max, has_sensors=True)
    rates = TelemetryRates()
    out: list[tuple[type, tuple]] = []
    for record in _flown_records(method):
        out += encoder.step(record, rates, 1234, 7, 42, plant_reachable=True)
        out.append(encoder.actuator_controls(record.state_time_usec, record.command_u, record.armed))
    out += encoder.status_text(StatusText(4, "short"))
    out += encoder.status_text(StatusText(6, "x" * 120))  # chunked: id and chunk_seq
    out += encoder.status_text(StatusText(6, "y" * 100))  # a full last chunk: an empty one ends the text
    out.append(encoder.command_ack(CommandAck(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 255, 190)))
    out.append(encoder.param_value(ParamValue("CA_GAMMA", 1e6, 3, 20)))
    out.append(encoder.autopilot_version())
    out.append(encoder.ftp_nak([1, 0, 0, 5, 2, 0, 0, 0, 0, 0, 0, 0], 255, 190))
    out.append(encoder.plant_command(PlantCommand(mavlink2.MAV_CMD_INJECT_FAILURE, (102.0, 2.0, 1.0, 0, 0, 0, 0)),
                                     1, 25))
    out.append(encoder.heartbeat(3, False))
    return out


@pytest.mark.parametrize("key", [None, bytes(range(32))], ids=["unsigned", "signed"])
@pytest.mark.parametrize("method", ["ca1", "ca2"])
def test_every_message_the_fcs_sends_is_framed_from_values_as_pymavlink_frames_it(method: str,
                                                                                 key: bytes | None) -> None:
    messages = _everything_sent(method)
    kinds = {cls.msgname for cls, _ in messages}
    assert kinds >= {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED",
                     "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT", "NAMED_VALUE_INT", "ODOMETRY",
                     "DEBUG_FLOAT_ARRAY", "ESTIMATOR_STATUS", "STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE",
                     "AUTOPILOT_VERSION", "FILE_TRANSFER_PROTOCOL", "HIL_ACTUATOR_CONTROLS", "COMMAND_LONG"}
    # a wall clock that stands still: the codec's signing timestamps then advance by one per frame, as pymavlink's
    codec = Codec(1, 1, key=key, link_id=2, wall_s=lambda: 1.75e9)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.link_id, mav.signing.timestamp = 2, codec.timestamp
    frames = codec.encode_all(messages)
    for (cls, values), frame in zip(messages, frames, strict=True):
        assert len(values) == len(cls.fieldnames), cls.msgname  # every field given, extensions too
        message = cls(*values)
        assert frame == message.pack(mav), cls.msgname
        mav.seq = (mav.seq + 1) % 256
    # what pymavlink reads back is what was meant
    reader = mavlink2.MAVLink(None)
    decoded = [reader.decode(bytearray(f)) for f in frames]
    heartbeat = decoded[[m.get_type() for m in decoded].index("HEARTBEAT")]
    assert (heartbeat.type, heartbeat.autopilot, heartbeat.mavlink_version) == (
        mavlink2.MAV_TYPE_VTOL_TILTROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, 3)
    status = decoded[[m.get_type() for m in decoded].index("SYS_STATUS")]
    assert (status.load, status.errors_comm, status.drop_rate_comm) == (1000, 7, 42)  # load clipped to 100 %
    texts = [m for m in decoded if m.get_type() == "STATUSTEXT"]
    assert [(m.id, m.chunk_seq) for m in texts] == [(0, 0), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (2, 2)]
    odometry = [m for m in decoded if m.get_type() == "ODOMETRY"][-1]
    assert odometry.estimator_type == mavlink2.MAV_ESTIMATOR_TYPE_GPS_INS
    assert odometry.pose_covariance[0] == pytest.approx(1.001, rel=1e-7)  # float32 on the wire


def test_a_step_sends_each_stream_once_and_set_message_interval_silences_one() -> None:
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    encoder = TelemetryEncoder(vehicle.u_min, vehicle.u_max)
    record = _flown_records("ca2")[0]
    rates = TelemetryRates()
    messages = encoder.step(record, rates, 0, 0, plant_reachable=True)
    first = [cls.msgname for cls, _ in messages]
    assert first[0] == "HEARTBEAT" and first.count("DEBUG_VECT") == 4 and first.count("ATTITUDE") == 1
    # the attainable set's record: TAU_U = tau_c - tau_achieved, TAU_L, CA_SCALE and CA_ATTN from the allocation
    alloc = record.allocation
    vectors = {values[0]: values[2:] for cls, values in messages if cls.msgname == "DEBUG_VECT"}
    np.testing.assert_array_equal(vectors[b"TAU_U"], alloc.tau_c - alloc.tau_achieved)
    np.testing.assert_array_equal(vectors[b"TAU_L"], alloc.tau_linearised)
    floats = {values[1]: values[2] for cls, values in messages if cls.msgname == "NAMED_VALUE_FLOAT"}
    ints = {values[1]: values[2] for cls, values in messages if cls.msgname == "NAMED_VALUE_INT"}
    assert floats == {b"CA_SCALE": alloc.attainable_scaling}
    assert ints[b"CA_ATTN"] == (1 if alloc.attainable_scaling >= 1.0 else 0)
    rates.set_interval_us(MSG_ATTITUDE, -1)
    later = dataclasses.replace(record, t_s=record.t_s + 0.01)
    second = [cls.msgname for cls, _ in encoder.step(later, rates, 0, 0, plant_reachable=True)]
    assert "ATTITUDE" not in second and "HEARTBEAT" not in second and "LOCAL_POSITION_NED" in second


def test_the_plant_commands_are_normalised_onto_minus_one_to_one_and_clipped() -> None:
    """u_min..u_max onto -1..1, against the map in exact rational arithmetic: within a few rounding errors inside,
    exactly -1 at and below u_min and 1 at and above u_max; a NaN passes as NaN; the 16 - 2n unused controls are 0."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "six_fan.toml")
    encoder = TelemetryEncoder(vehicle.u_min, vehicle.u_max)
    rng = np.random.default_rng(5)
    span = vehicle.u_max - vehicle.u_min
    m = span.size
    for k in range(200):  # inside, on and beyond the limits; a NaN passes as NaN
        u = vehicle.u_min + span * rng.uniform(-0.2, 1.2, m)
        if k % 50 == 0:
            u[k % m] = np.nan
        if k % 7 == 0:
            u = np.where(rng.uniform(size=m) < 0.5, vehicle.u_min, vehicle.u_max)
        cls, (time_usec, controls, mode, flags) = encoder.actuator_controls(10_000 * k, u, k % 2 == 0)
        assert len(controls) == 16 and controls[m:] == [0.0] * (16 - m)
        for value, x, low, high in zip(controls, u.tolist(), vehicle.u_min.tolist(), vehicle.u_max.tolist()):
            if math.isnan(x):
                assert math.isnan(value)
            elif x <= low:
                assert value == -1.0
            elif x >= high:
                assert value == 1.0
            else:
                exact = 2 * (Fraction(x) - Fraction(low)) / (Fraction(high) - Fraction(low)) - 1
                assert -1.0 <= value <= 1.0 and abs(float(Fraction(value) - exact)) <= 1e-15, (x, low, high, value)
        assert (cls.msgname, time_usec, mode, flags) == ("HIL_ACTUATOR_CONTROLS", 10_000 * k, 128 * (k % 2 == 0), 1)


def test_heartbeat_says_an_arm_and_a_mode_switch_in_the_step_they_happen() -> None:
    """HEARTBEAT at 1 Hz, and at once when the armed state or the mode changed since the last one sent (a ground
    station's `status` right after `arm` then sees it armed); then 1 Hz again from there; never when disabled."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    encoder = TelemetryEncoder(vehicle.u_min, vehicle.u_max)
    record = _flown_records("ca2")[0]
    rates = TelemetryRates()
    t0 = record.t_s

    def beat(dt_s: float, **change: object) -> list[tuple[int, ...]]:
        step = dataclasses.replace(record, t_s=t0 + dt_s, **change)
        return [values for cls, values in encoder.step(step, rates, 0, 0, plant_reachable=True)
                if cls.msgname == "HEARTBEAT"]

    armed, mode = record.armed, record.mode
    assert len(beat(0.0)) == 1 and beat(0.01) == [] and beat(0.5) == []
    assert len(beat(0.51, armed=not armed)) == 1                 # the arm (or disarm): at once
    assert beat(0.52, armed=not armed) == [] and beat(1.0, armed=not armed) == []  # not due again yet: 1 s from 0.51
    assert len(beat(1.51, armed=not armed)) == 1
    assert len(beat(1.60, armed=not armed, mode=1 - mode)) == 1  # a mode switch: at once
    rates.set_interval_us(MSG_HEARTBEAT, -1)
    assert beat(1.70, armed=armed, mode=mode) == []              # disabled stays disabled


def _odometry_oracle(cov: np.ndarray) -> tuple[list[float], list[float]]:
    """T C T^T with T mapping the estimate's [x, h, u, w, theta, q] onto ODOMETRY's pose [x, y, z, roll, pitch,
    yaw] (z = -h) and velocity [vx, vy, vz, p, q, r] axes, each upper triangle row-major (numpy)."""
    to_pose = np.zeros((6, 6))
    to_pose[0, 0], to_pose[2, 1], to_pose[4, 4] = 1.0, -1.0, 1.0
    to_velocity = np.zeros((6, 6))
    to_velocity[0, 2], to_velocity[2, 3], to_velocity[4, 5] = 1.0, 1.0, 1.0
    rows, cols = np.triu_indices(6)
    return ((to_pose @ cov @ to_pose.T)[rows, cols].tolist(),
            (to_velocity @ cov @ to_velocity.T)[rows, cols].tolist())


def test_odometry_covariances_are_the_estimate_covariance_rotated_into_odometry_axes() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.normal(size=(6, 6))
        cov = a @ a.T
        assert odometry_covariances(cov.tolist()) == _odometry_oracle(cov)


def test_the_estimate_streams_carry_the_covariance_as_it_is() -> None:
    """ODOMETRY's covariances, EKF_COV's 21 upper-triangle values and ESTIMATOR_STATUS's accuracies from the
    record's 6 x 6 covariance (a float64 array)."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
    record = _flown_records("ca2")[-1]
    cov = np.asarray(record.estimate.covariance)
    messages = TelemetryEncoder(vehicle.u_min, vehicle.u_max, has_sensors=True).step(
        record, TelemetryRates(), 0, 0, plant_reachable=True)
    by_name = {cls.msgname: values for cls, values in messages}
    rows, cols = np.triu_indices(6)
    assert by_name["DEBUG_FLOAT_ARRAY"][3][:21] == cov[rows, cols].tolist()
    assert by_name["DEBUG_FLOAT_ARRAY"][3][21:] == [0.0] * 37
    assert tuple(by_name["ODOMETRY"][13:15]) == _odometry_oracle(cov)
    assert by_name["ESTIMATOR_STATUS"][8:10] == (np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1]))
