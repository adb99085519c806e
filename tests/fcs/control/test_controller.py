"""FlightController API: reset, modes, gains, integrators and the ControlOutput contract."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from fcs.config import FcsConfig, VehicleConfig
from fcs.control import GAIN_NAMES, ControlMode, FlightController, SetpointRejected

DEG = math.pi / 180.0
DT = 0.01
HOVER = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1000.0])


@pytest.fixture
def fc(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> FlightController:
    controller = FlightController(vehicle, fcs_settings)
    controller.reset(HOVER, 0.0)
    return controller


def test_mode_values_are_the_heartbeat_custom_mode() -> None:
    assert int(ControlMode.POSITION) == 0 and int(ControlMode.VELOCITY) == 1
    assert ControlMode(1) is ControlMode.VELOCITY


def test_use_before_reset_is_an_error(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    controller = FlightController(vehicle, fcs_settings)
    with pytest.raises(RuntimeError, match="reset"):
        controller.update(HOVER, DT)
    with pytest.raises(RuntimeError, match="reset"):
        controller.command_pitch(theta_rad=0.0)


def test_reset_takes_the_current_state_as_reference(fc: FlightController) -> None:
    state = np.array([1.0, -0.5, 0.02, 3.0 * DEG, 12.0, -250.0])
    assert fc.reset(state, 4.5) == []
    assert fc.mode == ControlMode.POSITION and fc.time_s == 4.5
    out = fc.update(state, DT)
    assert (out.x_ref_m, out.h_ref_m, out.theta_ref_rad) == (12.0, 250.0, 3.0 * DEG)
    # No error and zero integrators: the demand is zero inertial velocity and zero pitch rate.
    assert out.vx_ref_m_per_s == 0.0 and out.vz_ref_m_per_s == 0.0 and out.q_ref_rad_per_s == 0.0
    assert fc.time_s == pytest.approx(4.51, abs=1e-15)


def test_reset_clamps_references_into_the_limits(fc: FlightController) -> None:
    state = HOVER.copy()
    state[3] = 12.0 * DEG
    notes = fc.reset(state, 0.0)
    assert len(notes) == 1 and notes[0].startswith("pitch 12 deg") and "clamped to 10 deg" in notes[0]
    assert fc.update(state, DT).theta_ref_rad == 10.0 * DEG


def test_reset_rejects_bad_input(fc: FlightController) -> None:
    with pytest.raises(ValueError, match="state"):
        fc.reset(np.zeros(4), 0.0)
    with pytest.raises(ValueError, match="t_s"):
        fc.reset(HOVER, math.nan)


def test_output_contract(fc: FlightController) -> None:
    fc.command_pitch(theta_rad=2.0 * DEG)
    out = fc.update(HOVER, DT)
    for name in ("tau_c", "y_ref", "y_ref_dot"):
        array = getattr(out, name)
        assert array.shape == (3,) and array.dtype == float
        with pytest.raises(ValueError):
            array[0] = 1.0  # read-only
    assert out.q_ref_rad_per_s == out.y_ref[2]
    assert out.mode is ControlMode.POSITION
    with pytest.raises(AttributeError):
        out.h_ref_m = 0.0  # type: ignore[misc]


def test_body_references_are_the_rotated_inertial_demand(fc: FlightController) -> None:
    """y_ref[:2] = R(theta)^T [vx_ref, vz_ref] (inverse of eqs 10-11) at a pitched state."""
    state = np.array([0.0, 0.0, 0.0, 8.0 * DEG, 0.0, -1000.0])
    fc.reset(state, 0.0)
    fc.command_position(x_m=10.0, h_m=1010.0, state=state)
    out = fc.update(state, DT)
    c, s = math.cos(8 * DEG), math.sin(8 * DEG)
    assert out.vx_ref_m_per_s == 5.0 and out.vz_ref_m_per_s == -5.0  # the ramp rates fed forward
    np.testing.assert_allclose(out.y_ref[:2], [5.0 * c + 5.0 * s, 5.0 * s - 5.0 * c], rtol=0, atol=1e-14)
    # Rotating the body references back with eqs (10)-(11) recovers the inertial demand.
    u_r, w_r = out.y_ref[:2]
    np.testing.assert_allclose([u_r * c + w_r * s, w_r * c - u_r * s], [5.0, -5.0], rtol=0, atol=1e-14)


def test_y_ref_dot_theta_dot_via_q(fc: FlightController) -> None:
    """Pitching at q with a constant inertial demand: u_r_dot = -q w_r, w_r_dot = q u_r, q_r_dot = 0."""
    state = np.array([0.0, 0.0, 0.05, 0.0, 0.0, -1000.0])
    fc.reset(state, 0.0)
    fc.command_position(x_m=100.0, state=state)
    out = fc.update(state, DT)
    u_r, w_r, _ = out.y_ref
    np.testing.assert_allclose(out.y_ref_dot, [-0.05 * w_r, 0.05 * u_r, 0.0], rtol=0, atol=1e-15)


def test_command_position_switches_mode_and_command_velocity_back(fc: FlightController) -> None:
    fc.command_velocity(vx_m_per_s=2.0, vz_m_per_s=0.0, state=HOVER)
    assert fc.mode == ControlMode.VELOCITY
    fc.command_position(h_m=1001.0, state=HOVER)
    assert fc.mode == ControlMode.POSITION
    out = fc.update(HOVER, DT)
    assert out.mode == ControlMode.POSITION and out.h_ref_m == 1000.0  # ramp starts from the held altitude


def test_set_same_mode_is_a_no_op(fc: FlightController) -> None:
    fc.command_position(h_m=1010.0, state=HOVER)
    for _ in range(100):
        fc.update(HOVER, DT)
    twin = copy.deepcopy(fc)
    assert fc.set_mode(ControlMode.POSITION, HOVER) == []
    a, b = fc.update(HOVER, DT), twin.update(HOVER, DT)
    assert a.h_ref_m == b.h_ref_m == pytest.approx(1005.0)  # the climb goes on


def test_set_mode_rejects_unknown_modes(fc: FlightController) -> None:
    with pytest.raises(ValueError):
        fc.set_mode(2, HOVER)
    assert fc.mode == ControlMode.POSITION


def test_velocity_mode_references_report_the_held_position(fc: FlightController) -> None:
    state = np.array([0.0, 0.0, 0.0, 0.0, 7.0, -900.0])
    fc.set_mode(ControlMode.VELOCITY, state)
    out = fc.update(state, DT)
    assert (out.x_ref_m, out.h_ref_m) == (7.0, 900.0)


def test_gains_and_set_gain(fc: FlightController) -> None:
    gains = fc.gains()
    assert set(gains) == set(GAIN_NAMES) == {
        "NDI_K_U", "NDI_K_W", "NDI_K_Q", "OUT_K_HP", "OUT_K_HI", "OUT_K_THP", "OUT_K_XP", "OUT_K_XI"
    }
    assert gains["NDI_K_U"] == 1.5 and gains["OUT_K_XI"] == 0.005  # Table 2
    with pytest.raises(TypeError):
        gains["NDI_K_U"] = 2.0  # type: ignore[index]
    # A w-velocity error of 1 m/s: F_Z changes by m k_w.
    state = HOVER.copy()
    state[1] = 1.0
    before = fc.update(state, DT).tau_c[1]
    fc.set_gain("NDI_K_W", 3.0)
    assert fc.gains()["NDI_K_W"] == 3.0
    after = fc.update(state, DT).tau_c[1]
    assert after - before == pytest.approx(-1.5, abs=1e-12)  # 1 kg * (3 - 1.5) / s * (0 - 1 m/s)


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf, "1.0", True])
def test_set_gain_rejects_bad_values(fc: FlightController, value: object) -> None:
    with pytest.raises(ValueError, match="OUT_K_HP"):
        fc.set_gain("OUT_K_HP", value)  # type: ignore[arg-type]
    assert fc.gains()["OUT_K_HP"] == 1.5


def test_set_gain_rejects_unknown_names(fc: FlightController) -> None:
    with pytest.raises(KeyError, match="NDI_K_X"):
        fc.set_gain("NDI_K_X", 1.0)
    with pytest.raises(KeyError):
        fc.set_gain("ndi_k_u", 1.0)  # names are exact


def _state_below_reference() -> np.ndarray:
    state = HOVER.copy()
    state[5] = -998.0  # 2 m below the 1000 m reference: a persistent altitude error (demand inside the 5 m/s climb limit)
    state[4] = -2.0  # 2 m behind the x reference
    return state


def test_integrators_and_hold(fc: FlightController) -> None:
    """The integral terms grow with a persistent error (k_hi e dt per step), and stand still while held."""
    state = _state_below_reference()
    first = fc.update(state, DT)
    second = fc.update(state, DT)
    # One step of I_h: k_hi * 2 m * 0.01 s = 0.004 m/s more climb demand; I_x: 0.005 * 2 * 0.01.
    assert second.vz_ref_m_per_s - first.vz_ref_m_per_s == pytest.approx(-0.2 * 2.0 * DT, rel=1e-9)
    assert second.vx_ref_m_per_s - first.vx_ref_m_per_s == pytest.approx(0.005 * 2.0 * DT, rel=1e-9)
    held = [fc.update(state, DT, hold_integrators=True) for _ in range(3)]
    assert held[0].vz_ref_m_per_s == held[1].vz_ref_m_per_s == held[2].vz_ref_m_per_s
    assert held[0].vx_ref_m_per_s == held[2].vx_ref_m_per_s
    resumed = fc.update(state, DT)
    assert resumed.vz_ref_m_per_s == held[2].vz_ref_m_per_s  # used before this step's integration
    assert fc.update(state, DT).vz_ref_m_per_s < resumed.vz_ref_m_per_s


def test_integral_gain_change_does_not_jump_the_demand(fc: FlightController) -> None:
    state = _state_below_reference()
    for _ in range(50):
        fc.update(state, DT)
    twin = copy.deepcopy(fc)
    fc.set_gain("OUT_K_HI", 1.0)
    fc.set_gain("OUT_K_XI", 0.5)
    a, b = fc.update(state, DT), twin.update(state, DT)
    assert a.tau_c.tobytes() == b.tau_c.tobytes()


def test_setpoint_rejected_is_a_value_error_with_a_reason(fc: FlightController) -> None:
    with pytest.raises(SetpointRejected) as info:
        fc.command_position(h_m=3500.0, state=HOVER)
    assert isinstance(info.value, ValueError)
    assert "altitude 3500 m outside [-1000, 3000] m" in info.value.reason


def test_altitude_loop_demand_stays_inside_the_climb_envelope(fc: FlightController) -> None:
    """Far below / above the reference, the vertical-speed demand is Table 2's climb / descent limit, and the
    altitude integrator does not wind up while clipped."""
    far_below = HOVER.copy()
    far_below[5] = -950.0  # 50 m below: the PI alone would ask for 75 m/s of climb
    outs = [fc.update(far_below, DT) for _ in range(5)]
    assert all(o.vz_ref_m_per_s == -5.0 for o in outs)  # climb_rate_max_m_per_s, NED down positive
    far_above = HOVER.copy()
    far_above[5] = -1050.0
    outs = [fc.update(far_above, DT) for _ in range(5)]
    assert all(o.vz_ref_m_per_s == 4.0 for o in outs)  # descent_rate_max_m_per_s
    # Back at the reference the demand is zero again: nothing was integrated while clipped.
    assert fc.update(HOVER, DT).vz_ref_m_per_s == 0.0
