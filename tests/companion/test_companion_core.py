"""Companion core without I/O: supervisor rules, setpoint mapping, gravity filter, configuration."""

import math

import numpy as np
import pytest

from companion.config import load_companion_config
from companion.gravity import ComplementaryGravity, gravity_from_attitude
from ibvs_common.frames import quat_from_euler, quat_integrate
from companion.setpoints import OutputConfig, RateCommand, SetpointMapper, TorqueCommand
from companion.supervisor import FailsafeConfig, Output, Request, StartupConfig, State, Supervisor
from ibvs_common.tomlconfig import ConfigError
from tests.conftest import ROOT


def _supervisor(arm=True):
    return Supervisor(StartupConfig(stream_before_offboard_s=1.0, arm=arm, retry_s=0.5), FailsafeConfig())


def test_start_up_sequence_waits_streams_then_asks_offboard_and_arm():
    sup = _supervisor()
    assert sup.tick(0.0, 0.0, False).output is Output.NONE  # no FCU yet
    sup.on_fcu_heartbeat(0.0)
    assert sup.state == State.WAIT_FEATURES and sup.tick(0.0, None, False).output is Output.NONE
    assert sup.tick(0.1, 0.0, False).output is Output.CONTROL and sup.state == State.STREAMING
    assert sup.tick(0.9, 0.01, False).requests == ()
    d = sup.tick(1.1, 0.01, False)
    assert d.requests == (Request.OFFBOARD,) and sup.state == State.OFFBOARD_PENDING
    assert sup.tick(1.2, 0.01, False).requests == ()  # no retry before retry_s
    assert sup.tick(1.7, 0.01, False).requests == (Request.OFFBOARD,)  # retried
    sup.on_ack(Request.OFFBOARD, True)
    assert sup.state == State.OFFBOARD_PENDING  # an ACK is not the mode: the heartbeat must show it
    assert sup.tick(1.71, 0.0, False).requests == (Request.HEARTBEAT,)
    sup.on_fcu_heartbeat(1.72, offboard=True)
    assert sup.tick(1.72, 0.0, False).requests == (Request.ARM,)
    sup.on_ack(Request.ARM, True)
    assert sup.state == State.ARM_PENDING  # nor is an armed ACK the armed state
    assert sup.tick(1.74, 0.0, False).requests == (Request.HEARTBEAT,)
    sup.on_fcu_heartbeat(1.75, offboard=True, armed=True)
    assert sup.state == State.ACTIVE and sup.tick(1.76, 0.0, False).requests == ()


def test_an_acknowledged_arming_the_heartbeat_does_not_show_is_asked_again():
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0)
    sup.tick(0.0, 0.0, False)
    sup.tick(1.1, 0.0, False)
    sup.on_ack(Request.OFFBOARD, True)
    sup.on_fcu_heartbeat(1.2, offboard=True, armed=False)
    assert sup.tick(1.2, 0.0, False).requests == (Request.ARM,)
    sup.on_ack(Request.ARM, True)
    sup.on_fcu_heartbeat(1.3, offboard=True, armed=False)  # acknowledged, yet still disarmed
    assert sup.state == State.ARM_PENDING and sup.tick(1.8, 0.0, False).requests == (Request.ARM,)


def test_an_acknowledged_mode_the_heartbeat_does_not_show_is_asked_again():
    # PX4 answers DO_SET_MODE OFFBOARD with ACCEPTED even when it then stays in its mode
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0)
    sup.tick(0.0, 0.0, False)
    assert sup.tick(1.1, 0.0, False).requests == (Request.OFFBOARD,)
    sup.on_ack(Request.OFFBOARD, True)
    assert sup.tick(1.2, 0.0, False).requests == (Request.HEARTBEAT,)
    sup.on_fcu_heartbeat(1.3, offboard=False)
    assert sup.state == State.OFFBOARD_PENDING and sup.tick(1.7, 0.0, False).requests == (Request.OFFBOARD,)
    sup.on_fcu_heartbeat(1.8)  # a heartbeat that cannot tell the mode changes nothing
    assert sup.state == State.OFFBOARD_PENDING


def test_stale_or_rejected_features_hold_then_land():
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0)
    sup.tick(0.0, 0.0, False)
    assert sup.tick(0.1, 0.1, True).output is Output.HOLD  # a rejected frame
    assert sup.tick(0.3, 0.25, False).output is Output.HOLD  # older than 200 ms
    assert sup.tick(0.4, 0.0, False).output is Output.CONTROL
    d = sup.tick(3.0, 2.1, False)
    assert d.output is Output.NONE and d.requests == (Request.LAND,) and sup.state == State.LANDING


def test_fcu_heartbeats_are_timed_in_the_fcus_clock_and_its_link_in_wall_time():
    # a SITL at a third of real time: a heartbeat per sim second is one per 3.3 wall s
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0, fc_time_s=0.0)
    sup.tick(0.0, 0.0, False)
    for k in range(1, 100):  # IMU samples keep the link alive; heartbeats every 1 s of FC time
        wall, fc = k * 0.1, k * 0.1 / 3.3
        sup.on_fcu_input(wall)
        if k % 33 == 0:
            sup.on_fcu_heartbeat(wall, fc_time_s=fc)
        sup.check_fcu(wall, fc)
    assert sup.state == State.STREAMING  # 9.9 s of wall time, 3 s of FC time, never lost
    sup.check_fcu(9.9, 3.0 + 3.1)  # the FCU's clock runs on, its heartbeats stopped
    assert sup.state == State.WAIT_FCU
    silent = _supervisor()
    silent.on_fcu_heartbeat(0.0, fc_time_s=0.0)
    silent.tick(0.0, 0.0, False)
    silent.check_fcu(3.1, 0.0)  # nothing at all for 3.1 s of wall time, whatever its clock says
    assert silent.state == State.WAIT_FCU


def test_fcu_loss_restart_and_stop():
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0)
    sup.tick(0.0, 0.0, False)
    sup.check_fcu(2.9)
    assert sup.state == State.STREAMING
    sup.check_fcu(3.1)
    assert sup.state == State.WAIT_FCU and sup.tick(0.1, 0.0, False).output is Output.NONE
    sup.on_fcu_heartbeat(4.0)
    sup.tick(0.2, 0.0, False)
    sup.on_fcu_restart()
    assert sup.state == State.WAIT_FEATURES
    sup.tick(0.3, 0.0, False)
    assert sup.stop() == (Request.LAND,) and sup.state == State.STOPPED
    assert _supervisor().stop() == ()


def test_rate_mapping_inverts_the_fc_rate_loop_in_frd():
    mapper = SetpointMapper(OutputConfig(mode="rates", thrust_max_n=24.0, rate_gain_nm_s=(0.6, 0.6, 1.0)))
    gyro = np.array([0.1, -0.2, 0.3])
    cmd = mapper.map(12.0, np.array([0.06, 0.12, -0.5]), gyro)
    assert isinstance(cmd, RateCommand) and cmd.thrust_norm == pytest.approx(0.5)
    flu = gyro + np.array([0.1, 0.2, -0.5])
    np.testing.assert_allclose(cmd.rates_frd_rad_s, [flu[0], -flu[1], -flu[2]])


def test_the_spring_attitude_is_where_the_torque_less_its_damping_is_zero():
    """``attitude_from_spring``: the measured attitude turned by (tau + gamma gyro) / K in roll and
    pitch, zero roll and pitch rates, the yaw as the rate mapping's; an attitude loop of gain a
    then asks for a (tau + gamma gyro) / K in roll and pitch (the plant's, as ArduCopter's)."""
    from ibvs_common.frames import quat_ned_frd_to_enu_flu
    from sitl_plant.flight_controller import FcParams, FlightController

    mapper = SetpointMapper(OutputConfig(mode="rates", attitude_from_spring=True, rate_gain_nm_s=(1.5, 1.5, 0.5)),
                            spring=(20.0, 25.0), damping=1.5)
    gyro, torque, attitude = np.array([0.1, -0.2, 0.3]), np.array([0.4, -0.6, 0.05]), quat_from_euler(0.1, -0.2, 0.7)
    cmd = mapper.map(12.0, torque, gyro, attitude)
    assert isinstance(cmd, RateCommand) and cmd.thrust_norm == pytest.approx(0.5)
    np.testing.assert_allclose(cmd.rates_frd_rad_s, [0.0, 0.0, -(0.3 + 0.05 / 0.5)])
    turn = np.array([(0.4 + 1.5 * 0.1) / 20.0, (-0.6 + 1.5 * -0.2) / 25.0, 0.0])
    asked = FlightController(FcParams(attitude_gain_1_s=(12.0, 12.0, 4.5))).attitude_loop(attitude, quat_ned_frd_to_enu_flu(cmd.attitude_ned_frd))
    np.testing.assert_allclose(asked, [12.0, 12.0, 4.5] * turn, atol=1e-12)
    # without the attitude (none measured yet) it maps to rates as ever
    assert SetpointMapper(OutputConfig(attitude_from_spring=True)).map(12.0, torque, gyro).attitude_ned_frd is None


def test_attitude_from_spring_without_a_spring_is_a_config_error(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[output]\nattitude_from_spring = true\n[controller]\nk_spring = [0.0, 10.0, 10.0]\n")
    with pytest.raises(ConfigError, match="attitude_from_spring"):
        load_companion_config(path, environ={})


def test_torque_mapping_normalizes_and_counts_saturation():
    mapper = SetpointMapper(OutputConfig(mode="torque", torque_max_nm=(2.0, 2.0, 0.5)))
    cmd = mapper.map(30.0, np.array([1.0, -1.0, 0.25]), np.zeros(3))
    assert isinstance(cmd, TorqueCommand)
    np.testing.assert_allclose(cmd.torque_frd_norm, [0.5, 0.5, -0.5])
    assert cmd.thrust_norm == 1.0 and mapper.thrust_saturations == 1
    cmd = mapper.map(5.0, np.array([10.0, 0.0, 0.0]), np.zeros(3))
    assert cmd.torque_frd_norm[0] == 1.0 and mapper.torque_saturations == 1


def test_complementary_filter_tracks_attitude_from_gyro_and_accelerometer():
    rng = np.random.default_rng(0)
    filt = ComplementaryGravity(accel_gain_1_s=0.5)
    q = quat_from_euler(0.05, -0.03, 0.4)
    bias = np.array([0.01, -0.01, 0.0])
    worst = 0.0
    for k in range(20000):
        t = k * 1e-3
        omega = np.array([0.3 * math.sin(t), 0.2 * math.cos(0.7 * t), 0.1])
        q = quat_integrate(q, omega, 1e-3)
        truth = gravity_from_attitude(q)
        accel = -9.81 * truth + rng.normal(0, 0.05, 3)  # hovering: specific force opposes gravity
        y = filt.update(omega + bias, accel, 1e-3)
        if t > 5.0:
            worst = max(worst, math.acos(min(1.0, float(y @ truth))))
    assert worst < 0.03  # rad, with a 0.01 rad/s gyro bias and no heading information


def test_config_precedence_flags_over_environment_over_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[output]\nmode = "torque"\n[mavlink]\nurl = "udpout:127.0.0.1:1"\n[failsafe]\nstale_hold_s = 0.3\n')
    env = {"IBVS_MAVLINK_URL": "udpout:127.0.0.1:2", "IBVS_FAILSAFE_STALE_HOLD_S": "0.4", "HOME": "/x"}
    config = load_companion_config(path, environ=env, overrides={"mavlink": {"url": "udpout:127.0.0.1:3"}})
    assert config.output.mode == "torque"
    assert config.failsafe.stale_hold_s == 0.4
    assert config.mavlink.url == "udpout:127.0.0.1:3"


@pytest.mark.parametrize(
    "text, env, message",
    [
        ("[output]\nmode = 'thrust'\n", {}, r"\[output\] mode: expected one of"),
        ("[outptu]\nmode = 'rates'\n", {}, "unknown table"),
        ("[failsafe]\nstale_hold_s = 3.0\n", {}, "stale_hold_s < stale_land_s"),
        ("", {"IBVS_NOPE_X": "1"}, "IBVS_NOPE_X"),
        ("[controller]\nk_spring = [1.0, 2.0]\n", {}, "expected 3 values"),
    ],
)
def test_bad_configuration_names_the_key(tmp_path, text, env, message):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_companion_config(path, environ=env)


def test_shipped_configs_load():
    for name in ("companion.toml", "sitl/companion.toml"):
        load_companion_config(ROOT / "configs" / name, environ={})


def test_complementary_filter_skips_non_finite_samples():
    filt = ComplementaryGravity()
    y0 = filt.update(np.zeros(3), np.array([0.0, 0.0, 9.81]), 1e-3)
    np.testing.assert_allclose(filt.update(np.array([math.nan, 0, 0]), np.array([0.0, 0.0, 9.81]), 1e-3), y0)
    assert np.all(np.isfinite(filt.update(np.zeros(3), np.array([0.0, 0.0, 9.81]), 1e-3)))


def test_a_vehicle_already_armed_when_the_daemon_starts_is_left_alone_unless_takeover_is_set():
    sup = Supervisor(StartupConfig(), FailsafeConfig())
    sup.on_fcu_heartbeat(0.0, offboard=False, armed=True)  # AUTO_RTL after a crashed daemon's flight
    assert sup.state == State.DONE
    assert sup.tick(5.0, 0.0, False) == sup.tick(5.1, 0.0, False) and sup.tick(5.2, 0.0, False).output is Output.NONE
    bold = Supervisor(StartupConfig(takeover=True), FailsafeConfig())
    bold.on_fcu_heartbeat(0.0, offboard=False, armed=True)
    assert bold.state == State.WAIT_FEATURES
    fresh = Supervisor(StartupConfig(), FailsafeConfig())
    fresh.on_fcu_heartbeat(0.0, offboard=False, armed=False)  # on the ground: ours to fly
    assert fresh.state == State.WAIT_FEATURES
