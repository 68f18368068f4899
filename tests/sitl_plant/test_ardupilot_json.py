"""The plant as ArduPilot SITL's JSON physics backend: the packet and line formats checked
analytically, then the plant process against a scripted ArduPilot-side peer (a separate process
parsing the lines as SIM_JSON.cpp does), with the frames and truth on Zenoh."""

import json
import math
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ibvs_common.frames import quat_enu_flu_to_ned_frd
from ibvs_sitl.case import load_case
from sitl_plant.ardupilot_json import PLUS, X, decode_servo_packet, rotor_thrusts, sensor_line, wrench
from sitl_plant.mixer import Mixer
from sitl_plant.rigid_body import RigidBodyState
from tests.processes import free_port, free_tcp_port, plant_truth_and_frames, running

PEER = Path(__file__).parents[1] / "peers" / "ardupilot_json_peer.py"
HOVER_CASE = str(Path(__file__).parents[1] / "cases" / "hover1m.toml")


def test_servo_packets_decode_and_bad_ones_say_why():
    packet = decode_servo_packet(struct.pack("<HHI16H", 18458, 1200, 7, *range(1000, 1016)))
    assert (packet.frame_rate_hz, packet.frame_count, packet.pwm_us[:2]) == (1200, 7, (1000, 1001))
    assert len(decode_servo_packet(struct.pack("<HHI32H", 29569, 400, 1, *([1500] * 32))).pwm_us) == 32
    with pytest.raises(ValueError, match="magic 1234"):
        decode_servo_packet(struct.pack("<HHI16H", 1234, 1, 1, *([0] * 16)))
    with pytest.raises(ValueError, match="expected 40"):
        decode_servo_packet(struct.pack("<HHI8H", 18458, 1, 1, *([0] * 8)))


def test_the_thrust_curve_is_quadratic_in_throttle_as_mot_thst_expo_1_inverts():
    assert rotor_thrusts([1000, 1500, 2000, 2500], 6.0).tolist() == [0.0, 1.5, 6.0, 6.0]


def test_the_plus_frame_is_the_papers_mixer_with_arducopter_motor_numbers():
    mixer = Mixer(0.3, 0.0158)
    ours = np.array([1.0, 2.0, 3.0, 4.0])  # front, left, back, right
    ardupilot = ours[[3, 1, 0, 2]]  # motor 1 right, 2 left, 3 front, 4 back
    thrust, torque = wrench(PLUS, ardupilot, 0.3, 0.0158)
    expected_thrust, expected_torque = mixer.wrench(ours)
    assert thrust == pytest.approx(expected_thrust) and torque == pytest.approx(expected_torque)


def test_the_x_frame_balances_at_equal_thrusts_and_rolls_toward_the_slower_side():
    thrust, torque = wrench(X, np.full(4, 2.0), 0.3, 0.0158)
    assert thrust == 8.0 and np.allclose(torque, 0.0)
    _, torque = wrench(X, np.array([2.0, 2.5, 2.5, 2.0]), 0.3, 0.0158)  # left motors (2, 3) faster
    assert torque[0] > 0 and abs(torque[1]) < 1e-12 and torque[2] == pytest.approx(0.0)  # +x FLU: roll right


def test_the_sensor_line_has_no_space_after_colons_and_is_ned_frd():
    q = np.array([math.cos(0.1), 0.0, 0.0, math.sin(0.1)])  # yawed 0.2 rad left of east
    state = RigidBodyState(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]), q, np.zeros(3))
    line = sensor_line(1.234, state, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 9.81])).decode()
    assert line.endswith("\n") and ": " not in line
    data = json.loads(line)
    assert data["position"] == [2.0, 1.0, -3.0] and data["velocity"] == pytest.approx([0.2, 0.1, -0.3])
    assert data["imu"]["gyro"] == [0.1, -0.2, -0.3] and data["imu"]["accel_body"] == [0.0, 0.0, -9.81]
    assert data["quaternion"] == pytest.approx(quat_enu_flu_to_ned_frd(q).tolist())


@pytest.mark.process
def test_the_plant_serves_a_scripted_ardupilot_in_lockstep_with_truth_and_frames_on_zenoh():
    port, zenoh_port = free_port(), free_tcp_port()
    hover_pwm = round(1000 + 1000 * math.sqrt(0.9 * 9.81 / 4 / 6.0))  # f = 6 N t^2 carries m g / 4
    plant = [sys.executable, "-m", "sitl_plant.server", "--physics-backend", "ardupilot-json", "--json-port", str(port),
             "--case", HOVER_CASE, "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"]
    with running(plant) as proc:
        time.sleep(1.5)
        with plant_truth_and_frames(zenoh_port) as (truth, frames):
            peer = subprocess.run([sys.executable, str(PEER), str(port), "3000", str(hover_pwm)],
                                  capture_output=True, text=True, timeout=120)
            time.sleep(0.3)
        log = proc.output()
    assert peer.returncode == 0, peer.stdout + peer.stderr + log
    result = json.loads(peer.stdout)
    assert result["bad_lines"] == 0 and result["resends"] == 0
    assert result["timestamp_steps"] == [0.001] and result["last"] == pytest.approx(3.0)
    first, last = result["states"][0], result["states"][-1]
    east, north, up = load_case(HOVER_CASE).start.position_m
    assert first["position"] == pytest.approx([north, east, -up], abs=1e-6)  # the case's start, NED
    assert abs(last["position"][2] - first["position"][2]) < 0.1  # hover PWM: it hovers (1 us PWM steps)
    assert first["accel_body"][2] == pytest.approx(-9.81, abs=0.05)  # specific force FRD: up is -z
    assert "released from hold" in log and len(frames) >= 80  # 3 s of 33 ms frames
    by_time = {round(r["time_us"] * 1e-6, 3): r for r in truth}
    for state in result["states"][5:]:
        r = by_time.get(round(state["timestamp"], 3))
        if r is not None:
            east, north, up = r["position_enu_m"]
            assert state["position"] == pytest.approx([north, east, -up], abs=1e-4)
