"""sitl-plant as a process against real pymavlink peers over UDP loopback (realtime clock)."""

import math
import time
from pathlib import Path

import pytest

from ibvs_common.mavlink_io import mavutil
from tests.processes import captured_packets, forged_signed_packet, free_port, free_tcp_port, gcs_link, hello, plant_args, running, wait_for

pytestmark = pytest.mark.process

mav = mavutil.mavlink
HOVER_CASE = str(Path(__file__).parents[1] / "cases" / "hover1m.toml")
OFFBOARD = (6 << 16)
AUTO_LAND = (4 << 16) | (6 << 24)
AUTO_RTL = (4 << 16) | (5 << 24)
STABILIZED = (7 << 16)
HOVER_THRUST = 0.9 * 9.81 / 24.0  # normalized by FC_THR_MAX_N


@pytest.fixture
def plant(request):
    """A realtime plant; ``request.param`` adds arguments (e.g. a case)."""
    port = free_port()
    extra = getattr(request, "param", ())
    with running(plant_args(port, free_tcp_port(), *extra)) as proc:
        link = gcs_link(port)
        try:
            hello(link)
        except AssertionError:
            raise AssertionError(proc.output())
        yield link, proc
        link.close()


def _command(link, command, *params, timeout_s=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    link.mav.command_long_send(1, 1, command, 0, *p)
    return wait_for(link, "COMMAND_ACK", timeout_s, lambda m: m.command == command)


def _stream_rates(link, seconds, thrust=HOVER_THRUST, rate_hz=50.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust)
        link.recv_match(blocking=True, timeout=1.0 / rate_hz)


def test_heartbeat_says_px4_quadrotor_disarmed_in_stabilized(plant):
    link, _ = plant
    hb = wait_for(link, "HEARTBEAT", 3.0)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == STABILIZED and hb.system_status == mav.MAV_STATE_STANDBY
    assert link.mavlink20()


def test_stream_rates_in_realtime_match_the_configuration(plant):
    link, _ = plant
    time.sleep(0.5)
    while link.recv_msg() is not None:  # drop what queued up before the measurement
        pass
    counts, first, last = {}, {}, {}
    start = time.monotonic()
    while time.monotonic() - start < 3.0:
        msg = link.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        kind = msg.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        stamp = getattr(msg, "time_boot_ms", None)
        if stamp is not None:
            first.setdefault(kind, stamp)
            last[kind] = stamp
    quaternion_hz = (counts["ATTITUDE_QUATERNION"] - 1) / ((last["ATTITUDE_QUATERNION"] - first["ATTITUDE_QUATERNION"]) / 1000.0)
    assert quaternion_hz == pytest.approx(1000.0, rel=0.10)  # sim time paced by the wall clock
    assert counts["ATTITUDE"] / 3.0 == pytest.approx(100.0, rel=0.10)  # Euler angles for ground stations
    assert counts["HIGHRES_IMU"] / 3.0 == pytest.approx(1000.0, rel=0.10)
    assert counts["ATTITUDE_QUATERNION"] / 3.0 == pytest.approx(1000.0, rel=0.10)
    assert counts["LOCAL_POSITION_NED"] / 3.0 >= 45.0
    assert counts["CAMERA_TRIGGER"] / 3.0 == pytest.approx(1 / 0.033, rel=0.15)
    assert {"HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "TIMESYNC"} <= set(counts)


def _mode_after(link, seconds=0.6):
    """The custom mode of the newest heartbeat after ``seconds`` (REQUEST_MESSAGE asks for one)."""
    time.sleep(seconds)
    link.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
    return wait_for(link, "HEARTBEAT", 2.0).custom_mode


def test_offboard_needs_a_recent_setpoint_and_is_acked_accepted_without_one_as_px4_does(plant):
    """Real PX4 SITL (upstream main, post-v1.18) answered DO_SET_MODE OFFBOARD with no setpoint
    ACCEPTED and stayed in its mode: a companion must read the mode from the heartbeat. PX4's
    commander (offboardCheck.cpp) asks only for a setpoint newer than COM_OF_LOSS_T."""
    link, _ = plant
    ack = _command(link, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    text = wait_for(link, "STATUSTEXT", 2.0, lambda m: "offboard refused" in m.text)
    assert text.severity == mav.MAV_SEVERITY_WARNING
    assert _mode_after(link) == STABILIZED
    assert _command(link, 31000).result == mav.MAV_RESULT_UNSUPPORTED
    # a setpoint older than COM_OF_LOSS_T (1 s) is not enough ...
    _stream_rates(link, 0.1, thrust=0.0)
    time.sleep(1.3)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    assert _mode_after(link, 0.0) == STABILIZED
    # ... one just before the request is, as MAVSDK's examples send it (at zero thrust: it stays
    # on the ground once armed)
    link.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.0)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    assert _mode_after(link, 0.0) == OFFBOARD
    assert _command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    link.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
    wait_for(link, "HEARTBEAT", 2.0, lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert _command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_ACCEPTED  # on the ground


def test_body_rates_count_only_with_both_roll_and_pitch_rate_bits_clear_as_px4_reads_them(plant):
    """PX4's mavlink_receiver: body_rates = !(mask & ROLL_RATE_IGNORE) && !(mask & PITCH_RATE_IGNORE);
    with the attitude ignored too the message is no setpoint, and its stream no stream."""
    link, proc = plant
    end = time.monotonic() + 1.3
    while time.monotonic() < end:
        link.mav.set_attitude_target_send(0, 1, 1, 128 | 2, [1, 0, 0, 0], 0.0, 0.0, 0.0, HOVER_THRUST)
        link.recv_match(blocking=True, timeout=0.02)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    assert _mode_after(link, 0.0) == STABILIZED  # no stream: it never was one
    _stream_rates(link, 1.2)  # mask 128: rates, as the companion sends them
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    wait_for(link, "HEARTBEAT", 2.0, lambda m: m.custom_mode == OFFBOARD)
    assert "no setpoint (PX4's rule)" in proc.output()


def test_nan_in_unused_command_parameters_is_read_as_zero_as_px4_does(plant):
    # MAVSDK fills unused COMMAND_LONG parameters with NaN; the plant once answered that with an error
    link, proc = plant
    nan = math.nan
    _stream_rates(link, 1.2)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6, nan, nan, nan, nan, nan).result == mav.MAV_RESULT_ACCEPTED
    assert _command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, nan, nan, nan, nan, nan, nan).result == mav.MAV_RESULT_ACCEPTED
    assert _command(link, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, nan, nan, nan, nan, nan, nan).result == 0
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 4000, nan, nan, nan, nan, nan).result == 0
    assert "not handled" not in proc.output()


def test_timesync_is_answered(plant):
    link, _ = plant
    link.mav.timesync_send(0, 123456789)
    reply = wait_for(link, "TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
    assert reply.tc1 > 0


@pytest.mark.parametrize("plant", [("--case", HOVER_CASE)], indirect=True)
def test_hover_holds_altitude_then_offboard_loss_lands_and_disarms(plant):
    link, proc = plant
    _stream_rates(link, 1.2)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    assert _command(link, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
    heights = []
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        link.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, HOVER_THRUST)
        msg = link.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.02)
        if msg is not None:
            heights.append(-msg.z)
    assert len(heights) > 300
    assert max(abs(h - 1.0) for h in heights) <= 0.05
    # stop streaming: failsafe after COM_OF_LOSS_T = 1 s, RTL as PX4 without RC (flown as a
    # level descent), disarm on touchdown
    failsafe = wait_for(link, "STATUSTEXT", 3.0, lambda m: "failsafe" in m.text)
    assert failsafe.severity == mav.MAV_SEVERITY_CRITICAL
    wait_for(link, "HEARTBEAT", 2.0, lambda m: m.custom_mode == AUTO_RTL)
    touchdown = wait_for(link, "STATUSTEXT", 10.0, lambda m: m.text.startswith("touchdown"))
    speed = float(touchdown.text.split()[2])
    assert 0.0 < speed <= 1.0
    wait_for(link, "HEARTBEAT", 3.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    ground = wait_for(link, "LOCAL_POSITION_NED", 1.0)
    assert -ground.z == pytest.approx(0.1, abs=1e-6)  # resting on the gear, not sinking


def test_setpoints_while_disarmed_move_nothing(plant):
    link, _ = plant
    _stream_rates(link, 0.6, thrust=1.0)
    pos = wait_for(link, "LOCAL_POSITION_NED", 1.0)
    assert -pos.z == pytest.approx(0.1, abs=1e-6)


def test_parameters_read_and_set_round_trip(plant):
    link, _ = plant
    link.mav.param_request_list_send(1, 1)
    names = {}
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
        if msg is not None:
            names[msg.param_id] = msg
            if len(names) == msg.param_count:
                break
    assert {"FC_THR_MAX_N", "FC_RATE_K_X", "COM_OF_LOSS_T", "SIM_MASS_KG"} <= set(names)
    assert names["SIM_MASS_KG"].param_value == pytest.approx(0.9)
    link.mav.param_set_send(1, 1, b"FC_RATE_K_X", 0.8, mav.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(link, "PARAM_VALUE", 2.0, lambda m: m.param_id == "FC_RATE_K_X")
    assert echo.param_value == pytest.approx(0.8)
    link.mav.param_request_read_send(1, 1, b"FC_RATE_K_X", -1)
    assert wait_for(link, "PARAM_VALUE", 2.0, lambda m: m.param_id == "FC_RATE_K_X").param_value == pytest.approx(0.8)
    link.mav.param_set_send(1, 1, b"SIM_MASS_KG", 2.0, mav.MAV_PARAM_TYPE_REAL32)
    assert wait_for(link, "PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_MASS_KG").param_value == pytest.approx(0.9)


@pytest.mark.parametrize("name, bad, kept", [
    ("FC_RATE_K_X", 0.0, 1.5),        # would leave the roll axis without a rate loop
    ("COM_OF_LOSS_T", 1e6, 1.0),      # would remove the offboard-loss failsafe
    ("MPC_LAND_SPEED", 0.0, 0.5),     # would hover instead of landing
    ("FC_THR_MAX_N", math.inf, 24.0),
])
def test_a_parameter_outside_its_bounds_is_refused_and_its_value_echoed(plant, name, bad, kept):
    link, _ = plant
    link.mav.param_set_send(1, 1, name.encode(), bad, mav.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(link, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert echo.param_value == pytest.approx(kept)
    text = wait_for(link, "STATUSTEXT", 2.0, lambda m: name in m.text)
    assert "refused" in text.text and "outside" in text.text


def test_garbage_and_nan_are_counted_not_fatal(plant):
    link, proc = plant
    link.write(b"\xfd\x09garbage-that-is-not-mavlink" * 20)
    link.mav.set_attitude_target_send(0, 1, 1, 128, [1, 0, 0, 0], math.nan, 0.0, 0.0, 0.5)
    status = wait_for(link, "SYS_STATUS", 3.0, lambda m: m.errors_comm > 0)
    assert status.errors_comm >= 1
    assert wait_for(link, "HEARTBEAT", 3.0)
    assert proc.popen.poll() is None


def test_signing_rejects_unsigned_wrongly_signed_and_forged_packets_and_one_forged_packet_locks_nothing(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple")
    port = free_port()
    with running(plant_args(port, free_tcp_port(), "--signing-key", str(key_file))) as proc:
        from ibvs_common.mavlink_io import load_signing_key

        good = gcs_link(port, system=250, signing_key=load_signing_key(key_file))
        hello(good)
        assert _command(good, 31000).result == mav.MAV_RESULT_UNSUPPORTED  # signed: answered
        for key in (None, b"\x01" * 32):
            bad = gcs_link(port, system=251, signing_key=key)
            bad.mav.heartbeat_send(6, 8, 0, 0, 0)
            bad.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            with pytest.raises(AssertionError):
                wait_for(bad, "COMMAND_ACK", 1.0)
            bad.close()
        hb = wait_for(good, "HEARTBEAT", 2.0)
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert wait_for(good, "SYS_STATUS", 2.0).errors_comm >= 2
        good.write(forged_signed_packet(250, 190))  # the good peer's own stream, timestamp 2^48-1
        assert _command(good, 31000).result == mav.MAV_RESULT_UNSUPPORTED  # still answered: nothing locked
        good.close()
    assert "bad_signature" in proc.output() and "unsigned_packet_on_a_signed_link" in proc.output()


def _no_ack(link, command, within_s=1.0) -> bool:
    try:
        wait_for(link, "COMMAND_ACK", within_s, lambda m: m.command == command)
    except AssertionError:
        return True
    return False


def test_a_signed_packet_replayed_on_another_link_or_to_a_restarted_plant_is_refused(tmp_path):
    from ibvs_common.mavlink_io import load_signing_key

    key_file = tmp_path / "key"
    key_file.write_text("another passphrase")
    key = load_signing_key(key_file)
    onboard, ground = free_port(), free_port()
    args = plant_args(onboard, free_tcp_port(), "--signing-key", str(key_file), "--gcs", f"udpin:127.0.0.1:{ground}")
    with running(args) as proc:
        peer = gcs_link(onboard, system=250, signing_key=key)
        hello(peer)
        sent = captured_packets(peer)
        assert _command(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mav.MAV_RESULT_ACCEPTED  # disarm: harmless
        disarm = sent[-1]
        thief = gcs_link(ground, system=251)
        thief.write(disarm)  # the same bytes on the ground-station link
        assert _no_ack(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM) and _no_ack(thief, mav.MAV_CMD_COMPONENT_ARM_DISARM)
        peer.close()
    assert "replayed" in proc.output()
    with running(args) as proc:  # the same key, the same (default) state file
        peer = gcs_link(onboard, system=250, signing_key=key)  # up (a slow start must not eat the replays)
        hello(peer)
        thief = gcs_link(onboard, system=251)
        for _ in range(3):
            thief.write(disarm)
            time.sleep(0.2)
        assert _no_ack(thief, mav.MAV_CMD_COMPONENT_ARM_DISARM)
        assert _command(peer, 31000).result == mav.MAV_RESULT_UNSUPPORTED  # a genuine new packet is accepted
    assert "replayed" in proc.output()


@pytest.mark.parametrize("plant", [("--case", HOVER_CASE)], indirect=True)
def test_mavlink_frd_ned_telemetry_converts_back_to_the_ground_truth(plant):
    """ATTITUDE_QUATERNION / LOCAL_POSITION_NED through companion.mavlink_frames = the case's start pose."""
    import numpy as np

    from ibvs_common.frames import ned_to_enu, quat_ned_frd_to_enu_flu
    from ibvs_sitl.case import load_case

    link, _ = plant
    start = load_case(HOVER_CASE).start
    q = wait_for(link, "ATTITUDE_QUATERNION", 2.0)
    pos = wait_for(link, "LOCAL_POSITION_NED", 2.0)
    back = quat_ned_frd_to_enu_flu(np.array([q.q1, q.q2, q.q3, q.q4]))
    assert min(np.abs(back - start.quat).max(), np.abs(back + start.quat).max()) < 1e-6
    np.testing.assert_allclose(ned_to_enu(np.array([pos.x, pos.y, pos.z])), start.position_m, atol=1e-6)
    att = wait_for(link, "ATTITUDE", 2.0)
    assert att.yaw == pytest.approx(math.pi / 2 - start.yaw_rad, abs=1e-6)  # NED heading of an ENU yaw


def test_sys_status_and_extended_sys_state_say_what_a_client_checks_before_arming(plant):
    link, _ = plant
    status = wait_for(link, "SYS_STATUS", 3.0)
    sensors = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
               | mav.MAV_SYS_STATUS_SENSOR_GPS)
    for bits in (status.onboard_control_sensors_present, status.onboard_control_sensors_enabled, status.onboard_control_sensors_health):
        assert bits & sensors == sensors
    assert status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK  # armable
    assert wait_for(link, "EXTENDED_SYS_STATE", 3.0).landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    gps = wait_for(link, "GPS_RAW_INT", 3.0)
    assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 8


def test_global_position_and_home_are_the_truth_around_the_gps_origin(plant):
    link, _ = plant
    _command(link, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION, math.nan, math.nan)
    home = wait_for(link, "HOME_POSITION", 3.0)
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)  # PX4 SITL's default home
    local = wait_for(link, "LOCAL_POSITION_NED", 3.0)
    glob = wait_for(link, "GLOBAL_POSITION_INT", 3.0)
    assert glob.relative_alt == pytest.approx(-local.z * 1000, abs=2)  # on the ground, standing on its gear
    assert glob.alt == pytest.approx(488000 - local.z * 1000, abs=2)
    assert abs(glob.lat - home.latitude) <= 1 and abs(glob.lon - home.longitude) <= 1  # below Point A = the origin


def _message_interval(link, message_id: int) -> int:
    link.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, message_id, 0, 0, 0, 0, 0, 0)
    return wait_for(link, "MESSAGE_INTERVAL", 3.0, lambda m: m.message_id == message_id).interval_us


def test_set_message_interval_changes_one_message_on_the_asking_link_and_get_reads_it_back(plant):
    link, _ = plant
    ack = _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 10_000, math.nan)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1).result == mav.MAV_RESULT_ACCEPTED
    assert _message_interval(link, mav.MAVLINK_MSG_ID_HIGHRES_IMU) == 10_000
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_MISSION_ITEM_INT, 1e5).result == mav.MAV_RESULT_DENIED
    time.sleep(0.3)
    while link.recv_msg() is not None:
        pass
    counts: dict[str, int] = {}
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        msg = link.recv_match(blocking=True, timeout=0.05)
        if msg is not None:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts.get("HIGHRES_IMU", 0) / 2.0 == pytest.approx(100.0, rel=0.15)
    assert "ATTITUDE" not in counts
    assert counts["ATTITUDE_QUATERNION"] / 2.0 == pytest.approx(1000.0, rel=0.15)  # the others keep their rate
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 0).result == mav.MAV_RESULT_ACCEPTED
    assert _message_interval(link, mav.MAVLINK_MSG_ID_HIGHRES_IMU) == 1000  # the link's default again


def test_messages_are_routed_between_links_by_their_target():
    onboard_port, gcs_port = free_port(), free_port()
    with running(plant_args(onboard_port, free_tcp_port(), "--gcs", f"udpin:127.0.0.1:{gcs_port}")) as proc:
        companion = gcs_link(onboard_port, 1, 191)
        ground = gcs_link(gcs_port, 255, 190)
        try:
            hello(companion)
            hello(ground)
            companion.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"from the companion")  # broadcast: forwarded
            text = wait_for(ground, "STATUSTEXT", 5.0, lambda m: m.get_srcComponent() == 191)
            assert text.text == "from the companion" and text.get_srcSystem() == 1
            ground.mav.command_long_send(1, 191, mav.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)  # to 1/191: forwarded
            cmd = wait_for(companion, "COMMAND_LONG", 5.0, lambda m: m.get_srcSystem() == 255)
            assert (cmd.target_system, cmd.target_component, cmd.command) == (1, 191, mav.MAV_CMD_DO_SET_SERVO)
            ground.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0)
            wait_for(ground, "COMMAND_ACK", 3.0, lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE)
            with pytest.raises(AssertionError):  # to 1/1: handled by the plant, not forwarded
                wait_for(companion, "COMMAND_LONG", 1.0, lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{proc.output()}") from None
        finally:
            companion.close()
            ground.close()


@pytest.mark.parametrize("plant", [("--autopilot", "ardupilot")], indirect=True)
def test_the_arducopter_personality_numbers_modes_as_arducopter_and_streams_only_when_asked(plant):
    link, _ = plant
    hb = wait_for(link, "HEARTBEAT", 3.0)
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    time.sleep(0.3)
    while link.recv_msg() is not None:
        pass
    with pytest.raises(AssertionError):
        wait_for(link, "HIGHRES_IMU", 1.0)  # nothing but HEARTBEAT until asked
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_DENIED  # RTL: not emulated
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 2500).result == mav.MAV_RESULT_DENIED
    assert _command(link, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 4000).result == mav.MAV_RESULT_ACCEPTED
    imu = [wait_for(link, "HIGHRES_IMU", 2.0).time_usec for _ in range(20)]
    assert {b - a for a, b in zip(imu, imu[1:])} == {4000}
    link.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 10, 1)  # MAVProxy's way
    assert wait_for(link, "ATTITUDE", 2.0)
    # GUIDED_NOGPS is granted without a setpoint stream, as ArduCopter grants it
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 20).result == mav.MAV_RESULT_ACCEPTED
    assert wait_for(link, "HEARTBEAT", 3.0, lambda m: m.custom_mode == 20)


def _sim_rate(link, seconds: float) -> float:
    """Sim seconds per wall second over ``seconds``, from HIGHRES_IMU's time_usec."""
    first = wait_for(link, "HIGHRES_IMU", 3.0)
    started = time.monotonic()
    last = first
    while time.monotonic() < started + seconds:
        last = link.recv_match(type="HIGHRES_IMU", blocking=True, timeout=0.1) or last
    return (last.time_usec - first.time_usec) * 1e-6 / (time.monotonic() - started)


def test_a_thousand_one_byte_datagrams_from_as_many_ports_neither_slow_the_plant_nor_get_answers(plant):
    import socket

    link, proc = plant
    port = link.destination_addr[1]
    junk = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(1000)]
    try:
        for s in junk:
            s.sendto(b"\xfd", ("127.0.0.1", port))
            s.setblocking(False)
        link.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert _sim_rate(link, 2.0) > 0.9  # realtime clock: pymavlink's own udpin made it 0.18
        answered = 0
        for s in junk:
            try:
                answered += bool(s.recv(300))
            except BlockingIOError:
                pass
        assert answered == 0
    finally:
        for s in junk:
            s.close()
    assert proc.popen.poll() is None


@pytest.mark.parametrize("target", [(2, 1), (1, 99)])
def test_setpoints_and_commands_for_another_system_or_component_move_nothing(plant, target):
    # PX4's receiver takes a targeted message only for its system (or 0) and component (or 0); the
    # plant once flew SET_ACTUATOR_CONTROL_TARGET for system 2 and landed on a DO_SET_MODE for 1/99
    link, proc = plant
    system, component = target
    end = time.monotonic() + 1.3
    while time.monotonic() < end:  # a stream that would satisfy the offboard rule, were it ours
        link.mav.set_attitude_target_send(0, system, component, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, HOVER_THRUST)
        link.mav.set_actuator_control_target_send(0, 0, system, component, [0.0, 0.0, 0.0, HOVER_THRUST, 0, 0, 0, 0])
        link.recv_match(blocking=True, timeout=0.02)
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    assert _mode_after(link, 0.0) == STABILIZED  # none of those setpoints counted
    link.mav.command_long_send(system, component, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0)  # AUTO_LAND, not ours
    link.mav.command_long_send(system, component, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(AssertionError):
        wait_for(link, "COMMAND_ACK", 1.0, lambda m: m.get_srcSystem() == 1 and m.command == mav.MAV_CMD_DO_SET_MODE)
    assert _mode_after(link, 0.0) == STABILIZED
    _stream_rates(link, 1.2)  # addressed to 1/1 the same stream counts
    assert _command(link, mav.MAV_CMD_DO_SET_MODE, 1, 6).result == mav.MAV_RESULT_ACCEPTED
    wait_for(link, "HEARTBEAT", 2.0, lambda m: m.custom_mode == OFFBOARD)
