"""The plant as PX4 SITL's external simulator: the message contents checked analytically in PX4's
units and frames, then the plant process against a scripted PX4-side peer (a separate process
that connects to the simulator port, as PX4's simulator_mavlink does), with the frames and the
truth on Zenoh."""

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ibvs_common.frames import quat_enu_flu_to_ned_frd, quat_from_euler
from ibvs_sitl.case import load_case
from sitl_plant.ardupilot_json import PLUS, wrench
from sitl_plant.config import GpsSettings
from sitl_plant.gps import EARTH_RADIUS_M
from sitl_plant.mixer import Mixer
from sitl_plant.px4_hil import FIELDS_UPDATED_ALL, MAG_NED_GAUSS, SENSOR_NOISE, hil_gps, hil_sensor, hil_state_quaternion, isa_pressure_hpa, motor_thrusts
from sitl_plant.rigid_body import RigidBodyState
from tests.processes import free_tcp_port, plant_truth_and_frames, running

PEER = Path(__file__).parents[1] / "peers" / "px4_hil_peer.py"
HOVER_CASE = str(Path(__file__).parents[1] / "cases" / "hover1m.toml")
ORIGIN = (GpsSettings().origin_lat_deg, GpsSettings().origin_lon_deg, GpsSettings().origin_alt_m)


def test_motor_outputs_are_linear_in_thrust_clamped_and_nan_is_off():
    assert motor_thrusts([0.0, 0.5, 1.0, 1.5, 0.9], 6.0).tolist() == [0.0, 3.0, 6.0, 6.0]
    assert motor_thrusts([math.nan, -0.2, 0.25, 0.25], 6.0).tolist() == [0.0, 0.0, 1.5, 1.5]


def test_px4s_plus_quad_drives_the_papers_mixer_through_its_motor_numbers():
    mixer = Mixer(0.3, 0.0158)
    ours = np.array([1.0, 2.0, 3.0, 4.0])  # front, left, back, right
    px4 = ours[[3, 1, 0, 2]]  # PX4 quad +: motor 1 right, 2 left, 3 front, 4 back
    thrust, torque = wrench(PLUS, motor_thrusts(px4 / 6.0, 6.0), 0.3, 0.0158)
    expected_thrust, expected_torque = mixer.wrench(ours)
    assert thrust == pytest.approx(expected_thrust) and torque == pytest.approx(expected_torque)


def test_the_isa_atmosphere_and_the_earth_field():
    assert isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    assert isa_pressure_hpa(500.0) == pytest.approx(954.6, abs=0.1)  # the standard-atmosphere table
    assert float(np.linalg.norm(MAG_NED_GAUSS)) == pytest.approx(0.479)
    assert math.degrees(math.atan2(MAG_NED_GAUSS[2], math.hypot(*MAG_NED_GAUSS[:2]))) == pytest.approx(63.5)
    assert math.degrees(math.atan2(MAG_NED_GAUSS[1], MAG_NED_GAUSS[0])) == pytest.approx(3.2)


def test_hil_sensor_is_body_frd_with_the_field_turned_into_the_body():
    heading_east = quat_from_euler(0.0, 0.0, 0.0)  # body x along ENU x: east
    state = RigidBodyState(np.array([3.0, 4.0, 10.0]), np.zeros(3), heading_east, np.zeros(3))
    args = hil_sensor(4000, [0.1, 0.2, 0.3], [0.0, 0.0, 9.81], state, 488.0)
    time_us, ax, ay, az, gx, gy, gz, mx, my, mz, pressure, diff, alt, temp, fields, sensor_id = args
    assert (time_us, fields, sensor_id, diff) == (4000, FIELDS_UPDATED_ALL, 0, 0.0)
    assert (ax, ay, az) == (0.0, -0.0, -9.81) and (gx, gy, gz) == (0.1, -0.2, -0.3)
    # facing east: body forward = east, right = south, down = down
    north, east, down = MAG_NED_GAUSS
    assert (mx, my, mz) == pytest.approx((east, -north, down))
    assert alt == pytest.approx(498.0) and pressure == pytest.approx(isa_pressure_hpa(498.0))
    assert temp == pytest.approx(15.0 - 0.0065 * 498.0)


def test_sensor_noise_keeps_px4s_stale_checks_quiet_and_is_small():
    state = RigidBodyState(np.array([0.0, 0.0, 1.0]), np.zeros(3), quat_from_euler(0.0, 0.0, 0.3), np.zeros(3))
    rng = np.random.default_rng(1)
    samples = np.array([hil_sensor(4000, [0.0] * 3, [0.0, 0.0, 9.81], state, 488.0, rng)[1:11] for _ in range(2000)])
    clean = np.array(hil_sensor(4000, [0.0] * 3, [0.0, 0.0, 9.81], state, 488.0)[1:11])
    assert len({tuple(row) for row in samples}) == 2000  # never the same reading twice
    spread = samples.std(axis=0)
    assert spread[:3] == pytest.approx([SENSOR_NOISE[0]] * 3, rel=0.1) and spread[3:6] == pytest.approx([SENSOR_NOISE[1]] * 3, rel=0.1)
    assert spread[9] == pytest.approx(SENSOR_NOISE[3], rel=0.1)
    assert np.abs(samples.mean(axis=0) - clean).max() < 1e-3


def test_hil_gps_and_the_ground_truth_in_px4s_units():
    state = RigidBodyState(np.array([3.0, 4.0, 10.0]), np.array([1.0, 2.0, -0.5]), quat_from_euler(0.1, -0.2, 0.3),
                           np.array([0.01, 0.02, 0.03]))
    time_us, fix, lat, lon, alt, eph, epv, speed, vn, ve, vd, cog, sats = hil_gps(8000, state, ORIGIN)
    assert (time_us, fix, sats) == (8000, 3, 10)
    assert lat == round((ORIGIN[0] + math.degrees(4.0 / EARTH_RADIUS_M)) * 1e7)
    assert lon == round((ORIGIN[1] + math.degrees(3.0 / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN[0]))))) * 1e7)
    assert alt == round((ORIGIN[2] + 10.0) * 1e3)
    assert (vn, ve, vd) == (200, 100, 50) and speed == round(math.hypot(200, 100))
    assert cog == round(math.degrees(math.atan2(100, 200)) * 100)
    truth = hil_state_quaternion(8000, state, [0.0, 0.0, 9.81], ORIGIN)
    assert truth[1] == pytest.approx(quat_enu_flu_to_ned_frd(state.quat).tolist())
    assert truth[2:5] == pytest.approx((0.01, -0.02, -0.03))
    assert truth[8:11] == (200, 100, 50) and truth[-1] == round(-9.81 / 9.80665 * 1000)


@pytest.mark.process
def test_the_plant_serves_a_scripted_px4_in_lockstep_with_its_sensors_truth_and_frames():
    port, zenoh_port = free_tcp_port(), free_tcp_port()
    hover_u = 0.9 * 9.81 / 4 / 6.0  # f = 6 N u carries m g / 4
    steps = 750  # 3 s of 4 ms exchanges
    plant = [sys.executable, "-m", "sitl_plant.server", "--physics-backend", "px4-hil", "--hil-port", str(port),
             "--case", HOVER_CASE, "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"]
    with running(plant) as proc:
        time.sleep(1.5)
        with plant_truth_and_frames(zenoh_port) as (truth, frames):
            peer = subprocess.run([sys.executable, str(PEER), str(port), str(steps), str(hover_u)],
                                  capture_output=True, text=True, timeout=150)
            time.sleep(0.3)
        log = proc.output()
    assert peer.returncode == 0, peer.stdout + peer.stderr + log
    result = json.loads(peer.stdout)
    # lockstep: one HIL_SENSOR per answer, 4 ms of sim time apart, starting one exchange in
    assert result["count"] == steps and result["steps"] == [4000] and result["first"] == [4000]
    assert [mav_command for mav_command, _ in result["acks"]] == [511] and result["acks"][0][1] == 0
    assert len(result["gps"]) == pytest.approx(steps / 25, abs=2)  # 10 Hz
    assert all(fix["time_usec"] % 100_000 == 0 for fix in result["gps"][1:])
    assert len(result["states"]) == pytest.approx(steps / 2, abs=3)  # every 5 ms asked: each second exchange
    assert "released from hold" in log and len(frames) >= 80  # 3 s of 33 ms frames
    by_time = {r["time_us"]: r for r in truth}
    compared = 0
    for sensor in result["sensors"][2:]:
        assert sensor["fields_updated"] == FIELDS_UPDATED_ALL
        assert sensor["zacc"] == pytest.approx(-9.81, abs=0.3) and abs(sensor["xgyro"]) < 0.05  # hovering, FRD
        assert math.sqrt(sensor["xmag"] ** 2 + sensor["ymag"] ** 2 + sensor["zmag"] ** 2) == pytest.approx(0.479, abs=4e-3)
        r = by_time.get(sensor["time_usec"])
        if r is not None:
            compared += 1
            assert sensor["pressure_alt"] == pytest.approx(ORIGIN[2] + r["position_enu_m"][2], abs=1e-3)
            assert sensor["abs_pressure"] == pytest.approx(isa_pressure_hpa(sensor["pressure_alt"]), abs=0.03)
    for fix in result["gps"][5:]:
        r = by_time.get(fix["time_usec"])
        if r is not None:
            compared += 1
            east, north, up = r["position_enu_m"]
            assert fix["lat"] == pytest.approx((ORIGIN[0] + math.degrees(north / EARTH_RADIUS_M)) * 1e7, abs=1)
            assert fix["alt"] == pytest.approx((ORIGIN[2] + up) * 1e3, abs=1)
    assert compared >= 5
    held = [sensor for sensor in result["sensors"][:2]]  # before the release: the same pose, other noise
    assert held[0]["xacc"] != held[1]["xacc"] and held[0]["zmag"] != held[1]["zmag"]
    start_up = load_case(HOVER_CASE).start.position_m[2]
    assert abs(truth[-1]["position_enu_m"][2] - start_up) < 0.1  # the hover outputs hover it
