"""The emulated flight controller, in process: mode rules, failsafe, inner-loop models, landing."""


import numpy as np
import pytest

from ibvs_common.frames import quat_from_euler
from sitl_plant.config import load_plant_config
from sitl_plant.flight_controller import AttitudeSetpoint, FlightController, Mode, RateSetpoint, TorqueSetpoint
from sitl_plant.plant import Plant
from tests.conftest import ROOT

LEVEL = quat_from_euler(0, 0, 0)
HOVER_CASE = ROOT / "tests" / "cases" / "hover1m.toml"


def _stream(fc, t0, t1, rate_hz=50.0):
    t = t0
    while t <= t1:
        fc.on_setpoint(RateSetpoint(np.zeros(3), 0.4), t)
        t += 1.0 / rate_hz
    return t


def test_offboard_needs_a_setpoint_newer_than_com_of_loss_t_yet_px4_acks_it_accepted():
    """Real PX4 SITL (upstream main, post-v1.18) answered DO_SET_MODE OFFBOARD with no setpoint
    ACCEPTED and stayed in its mode: only the heartbeat tells. PX4's commander (offboardCheck.cpp)
    asks for the last offboard_control_mode within COM_OF_LOSS_T, no stream length."""
    fc = FlightController()
    result = fc.request_mode(Mode.OFFBOARD, 0.0, LEVEL)
    assert result.accepted and fc.mode == Mode.STABILIZED
    assert "offboard refused" in fc.events[-1] and "offboard refused" in result.reason
    fc.on_setpoint(RateSetpoint((0.0, 0.0, 0.0), 0.4), 1.0)  # one setpoint, as MAVSDK's examples send it
    assert fc.request_mode(Mode.OFFBOARD, 1.001, LEVEL).accepted and fc.mode == Mode.OFFBOARD
    # a setpoint older than COM_OF_LOSS_T (1 s) is not recent
    old = FlightController()
    _stream(old, 0.0, 0.5)
    old.request_mode(Mode.OFFBOARD, 1.6, LEVEL)
    assert old.mode == Mode.STABILIZED


def test_disarmed_outputs_nothing_and_counts_ignored_setpoints():
    fc = FlightController()
    _stream(fc, 0.0, 0.2)
    assert fc.update(0.2, LEVEL, np.zeros(3), np.zeros(3), 0.001) == (0.0, pytest.approx(np.zeros(3)))
    assert fc.setpoints_ignored_disarmed == fc.setpoints_received > 0


def test_offboard_loss_after_timeout_is_a_failsafe_to_rtl_as_px4_does():
    """Real PX4 SITL with no RC went to AUTO.RTL when the stream stopped (~1.8 s after the last
    setpoint, COM_OF_LOSS_T 1 s); a 0.5 s gap kept OFFBOARD."""
    fc = FlightController()
    t = _stream(fc, 0.0, 1.2)
    fc.request_mode(Mode.OFFBOARD, t, LEVEL)
    fc.request_arm(True, force=False, landed=True)
    fc.update(t + 0.9, LEVEL, np.zeros(3), np.zeros(3), 0.001)
    assert fc.mode == Mode.OFFBOARD
    fc.update(t + 1.05, LEVEL, np.zeros(3), np.zeros(3), 0.001)
    assert fc.mode == Mode.AUTO_RTL and fc.failsafe_count == 1
    assert any(e.startswith("failsafe") for e in fc.events)
    thrust, _ = fc.update(t + 1.1, LEVEL, np.zeros(3), np.zeros(3), 0.001)
    assert thrust < fc.params.mass_kg * fc.params.gravity_m_s2  # flown as a level descent


def test_rate_loop_is_exactly_invertible():
    fc = FlightController()
    gyro = np.array([0.3, -1.2, 0.05])
    torque = np.array([0.12, -0.4, 0.02])
    rate_sp = gyro + torque / np.asarray(fc.params.rate_gain_nm_s)
    np.testing.assert_allclose(fc.rate_loop(rate_sp, gyro), torque, atol=1e-15)


def test_attitude_with_rates_fed_forward_flies_the_rates_when_the_attitude_is_the_vehicles():
    # what the companion sends with [output] rates_with_attitude: the measured attitude and the rates
    fc = FlightController()
    fc.armed, fc.mode = True, Mode.OFFBOARD
    q = quat_from_euler(0.1, -0.2, 0.3)
    gyro, rates = np.array([0.3, -1.2, 0.05]), np.array([0.5, 0.1, -0.2])
    fc.on_setpoint(AttitudeSetpoint(q, 0.4, rates), 0.0)
    _, torque = fc.update(0.0, q, gyro, np.zeros(3), 0.001)
    np.testing.assert_allclose(torque, fc.rate_loop(rates, gyro), atol=1e-12)
    ahead = quat_from_euler(0.1, -0.2, 0.35)  # the target ahead in yaw: the attitude loop adds its rate
    fc.on_setpoint(AttitudeSetpoint(ahead, 0.4, rates), 0.0)
    _, torque = fc.update(0.0, q, gyro, np.zeros(3), 0.001)
    assert torque[2] > fc.rate_loop(rates, gyro)[2]


def test_torque_setpoint_is_normalized_flu_scaled_to_newton_metres():
    # the MAVLink adapter turns SET_ACTUATOR_CONTROL_TARGET's FRD controls into this FLU setpoint
    fc = FlightController()
    t = _stream(fc, 0.0, 1.2)
    fc.request_mode(Mode.OFFBOARD, t, LEVEL)
    fc.request_arm(True, force=False, landed=True)
    fc.on_setpoint(TorqueSetpoint(np.array([0.5, -0.25, 0.5]), 0.5), t)
    thrust, torque = fc.update(t, LEVEL, np.zeros(3), np.zeros(3), 0.001)
    assert thrust == pytest.approx(0.5 * fc.params.thrust_max_n)
    mx = fc.params.torque_max_nm
    np.testing.assert_allclose(torque, [0.5 * mx[0], -0.25 * mx[1], 0.5 * mx[2]])


def test_attitude_loop_turns_toward_the_setpoint():
    fc = FlightController()
    rates = fc.attitude_loop(LEVEL, quat_from_euler(0.1, 0.0, 0.0))
    assert rates[0] == pytest.approx(fc.params.attitude_gain_1_s[0] * 0.1) and abs(rates[1]) < 1e-12
    rates = fc.attitude_loop(LEVEL, quat_from_euler(0.0, 0.0, -0.2))
    assert rates[2] == pytest.approx(-0.2 * fc.params.attitude_gain_1_s[2])


def test_disarm_in_air_needs_force():
    fc = FlightController()
    fc.request_arm(True, force=False, landed=True)
    assert not fc.request_arm(False, force=False, landed=False).accepted
    assert fc.request_arm(False, force=True, landed=False).accepted


def _release(plant):
    fc = plant.fc
    t = _stream(fc, 0.0, 1.2)
    plant.k = int(round(t / plant.step_s))
    assert fc.request_mode(Mode.OFFBOARD, plant.time_s, plant.state.quat).accepted
    assert fc.request_arm(True, force=False, landed=plant.landed()).accepted


def test_plant_holds_a_case_start_until_armed_in_offboard_then_hovers():
    plant = Plant(load_plant_config(None, HOVER_CASE))
    start = plant.state.position_m.copy()
    for _ in range(500):
        plant.advance()
    np.testing.assert_array_equal(plant.state.position_m, start)
    assert plant.held
    _release(plant)
    hover = plant.config.vehicle.mass_kg * 9.81 / plant.fc.params.thrust_max_n
    for _ in range(2000):
        plant.fc.on_setpoint(RateSetpoint(np.zeros(3), hover), plant.time_s)
        plant.advance()
    assert not plant.held
    assert np.linalg.norm(plant.state.position_m - start) < 1e-3


def test_land_from_one_metre_touches_down_gently_and_disarms():
    plant = Plant(load_plant_config(None, HOVER_CASE))
    _release(plant)
    plant.advance()
    assert plant.fc.request_land(plant.state.quat).accepted
    for _ in range(8000):
        plant.advance()
        if not plant.fc.armed:
            break
    assert not plant.fc.armed and plant.on_ground
    assert len(plant.touchdown_speeds_m_s) == 1 and 0.2 < plant.touchdown_speeds_m_s[0] <= 1.0
    assert plant.state.position_m[2] == pytest.approx(plant.config.ground.gear_height_m)
    assert "landed, disarmed" in plant.fc.events


def test_plant_without_a_case_stands_on_the_ground_below_point_a():
    plant = Plant(load_plant_config(None))
    for _ in range(300):
        plant.advance()
    np.testing.assert_allclose(plant.state.position_m, [0, 0, plant.config.ground.gear_height_m])
    np.testing.assert_allclose(plant.imu_sample.accel_m_s2, [0, 0, 9.81], atol=1e-9)
    assert not plant.fc.armed and plant.on_ground


def test_thrust_above_weight_lifts_off_and_the_ground_stops_a_fall():
    plant = Plant(load_plant_config(None))
    _release(plant)
    for _ in range(500):
        plant.fc.on_setpoint(RateSetpoint(np.zeros(3), 0.6), plant.time_s)
        plant.advance()
    assert plant.state.position_m[2] > 0.3
    for _ in range(3000):
        plant.fc.on_setpoint(RateSetpoint(np.zeros(3), 0.0), plant.time_s)
        plant.advance()
    assert plant.state.position_m[2] == pytest.approx(plant.config.ground.gear_height_m)
    assert plant.touchdown_speeds_m_s and plant.touchdown_speeds_m_s[-1] > 0.5
