"""The plant's telemetry, personalities and command handling, without a socket."""

import math

import numpy as np
import pytest

from ibvs_common.frames import quat_from_euler
from ibvs_common.mavlink_io import mavutil, px4_custom_mode
from sitl_plant import commands
from sitl_plant.config import PlantConfig
from sitl_plant.flight_controller import Mode, RateSetpoint
from sitl_plant.personality import ARDUCOPTER, PX4, personality_of
from sitl_plant.plant import Plant
from sitl_plant.streams import Streams
from sitl_plant.telemetry import StepTelemetry

mav = mavutil.mavlink


@pytest.fixture
def plant():
    return Plant(PlantConfig())


def test_heartbeat_numbers_each_mode_in_the_played_stacks_terms(plant):
    assert StepTelemetry(plant, PX4).message("HEARTBEAT")[1][1:4:2] == (mav.MAV_AUTOPILOT_PX4, px4_custom_mode(7))
    assert StepTelemetry(plant, ARDUCOPTER).message("HEARTBEAT")[1][1:4:2] == (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)


def test_highres_imu_is_the_plants_imu_sample_in_frd_at_sim_time(plant):
    plant.advance()
    method, args = StepTelemetry(plant, PX4).message("HIGHRES_IMU")
    gyro, accel = plant.imu_sample.gyro_rad_s, plant.imu_sample.accel_m_s2
    assert method == "highres_imu_send" and args[0] == plant.time_us
    assert np.allclose(args[1:4], [accel[0], -accel[1], -accel[2]]) and np.allclose(args[4:7], [gyro[0], -gyro[1], -gyro[2]])


def test_local_position_is_the_truth_in_ned(plant):
    _, args = StepTelemetry(plant, PX4).message("LOCAL_POSITION_NED")
    x, y, z = plant.state.position_m
    assert np.allclose(args[1:4], [y, x, -z])


@pytest.mark.parametrize("personality, main, sub", [(PX4, 6, 0), (ARDUCOPTER, 20, 0)])
def test_do_set_mode_in_each_stacks_numbers_asks_for_offboard(plant, personality, main, sub):
    plant.fc.on_setpoint(RateSetpoint(np.zeros(3), 0.0), plant.time_s)
    result = commands.vehicle_command(plant, personality, mav.MAV_CMD_DO_SET_MODE, (1, main, sub, 0, 0, 0, math.nan))
    assert result.accepted


def test_a_mode_the_stack_does_not_have_is_refused_in_its_words(plant):
    assert not commands.set_mode(plant, ARDUCOPTER, 1, 6, 0).accepted  # ArduCopter's RTL
    assert plant.fc.events[-1] == "mode refused: ArduCopter mode 6 not emulated"
    assert PX4.mode_of(4, 6) is Mode.AUTO_LAND and PX4.set_mode_params(px4_custom_mode(4, 6)) == (4, 6)


def test_body_rates_with_a_roll_rate_ignored_are_no_setpoint_on_px4_only():
    assert isinstance(commands.attitude_target(PX4, 128 | 1, (1, 0, 0, 0), (0.1, 0.2, 0.3), 0.5), str)
    sp = commands.attitude_target(ARDUCOPTER, 128 | 1, (1, 0, 0, 0), (0.1, 0.2, 0.3), 0.5)
    assert isinstance(sp, RateSetpoint) and np.allclose(sp.rates_flu_rad_s, [0.1, -0.2, -0.3])


def test_an_attitude_setpoint_comes_back_in_enu_flu():
    q_ned_frd = [1.0, 0.0, 0.0, 0.0]  # FRD aligned with NED: the body faces north, ENU yaw +90 deg
    sp = commands.attitude_target(PX4, 7, q_ned_frd, (0.0, 0.0, 0.0), 0.4)
    assert np.allclose(np.abs(sp.quat_enu_flu), np.abs(quat_from_euler(0.0, 0.0, math.pi / 2)), atol=1e-9)


def test_arducopter_streams_only_heartbeat_until_asked_and_refuses_400_hz_and_faster():
    config = PlantConfig()
    streams = Streams(config.telemetry, 0.001, ARDUCOPTER)
    assert [n for n, every in streams.every.items() if every] == ["HEARTBEAT"]
    assert not streams.set_interval(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 2500).accepted
    assert streams.set_interval(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 4000).accepted and streams.interval_us(mav.MAVLINK_MSG_ID_HIGHRES_IMU) == 4000
    assert personality_of("px4") is PX4
    with pytest.raises(ValueError, match="unknown autopilot"):
        personality_of("betaflight")
