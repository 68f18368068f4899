"""A scripted stand-in for ``arducopter --model JSON``: the command line ``ibvs-sitl`` gives
ArduCopter, its JSON physics exchange, and the little of its MAVLink the companion needs, in the
order ArduPilot's SITL main loop does things (the physics wait, then the loop's MAVLink: what
arrived is read, the streams due are written).

* ``--speedup``: sim time at most that many times the wall clock.
* JSON: one 16-channel servo packet (idle PWM; armed, the hover PWM of 0.9 kg) per 1 ms step to ``--sim-port-out``, then the
  physics line (parsed as SIM_JSON.cpp does, :mod:`ardupilot_json_peer`); resent after 1 s.
* MAVLink 2 on ``--serial0 udpclient:HOST:PORT`` as system 1 component 1 (autopilot 3,
  ArduCopter's GUIDED_NOGPS = 20): HEARTBEAT every sim second from 0.5 s; HIGHRES_IMU and
  ATTITUDE_QUATERNION only once asked (SET_MESSAGE_INTERVAL, ACKed); DO_SET_MODE and ARM ACKed.
* The record: for each HIGHRES_IMU sample, whether the companion's setpoint stamped with it was
  already on this socket when the next physics line came (the plant's relay promises that), the
  samples that got none before the next, and every setpoint in arrival order with the step it
  arrived at. Written to ``standin.json`` in the
  working directory at SIGTERM (``ibvs-sitl`` ends its children so).
"""

import json
import os
import signal
import socket
import struct
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
sys.path.insert(0, str(Path(__file__).parent))
from pymavlink import mavutil  # noqa: E402

from ardupilot_json_peer import parse_like_ardupilot  # noqa: E402

mav = mavutil.mavlink
GUIDED_NOGPS = 20
HOVER_PWM = 1606
"""Armed, every rotor at the PWM whose 6 N t^2 carries a quarter of 0.9 kg (the paper's cases)."""


def _option(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


def main(argv: list[str]) -> int:
    physics_port = int(_option(argv, "--sim-port-out"))
    speedup = float(_option(argv, "--speedup"))
    host, port = _option(argv, "--serial0").split(":", 1)[1].rsplit(":", 1)
    link = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=1, source_component=1, dialect="common")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    record = {"imu_sent": 0, "answered_in_time": 0, "answered_late": 0, "unanswered_us": [], "setpoints": [],
              "streams_asked_us": None, "no_command_seen": 0}
    done = []
    signal.signal(signal.SIGTERM, lambda *_: done.append(True))
    intervals: dict[int, int] = {}
    next_due: dict[int, int] = {}
    mode, armed, pending_imu = 0, False, None
    t_us, count, next_heartbeat_us = 0, 0, 500_000
    state = None
    began = time.monotonic()
    while not done:
        ahead_s = t_us * 1e-6 / speedup - (time.monotonic() - began)
        if ahead_s > 0:  # --speedup: at most this many times the wall clock, as SIM_Aircraft paces itself
            time.sleep(ahead_s)
        pwm = HOVER_PWM if armed else 1000
        packet = struct.pack("<HHI16H", 18458, 1000, count, *([pwm] * 4), *([1000] * 12))
        sock.sendto(packet, ("127.0.0.1", physics_port))
        while not done:
            try:
                line = sock.recv(65536).decode()
                break
            except socket.timeout:
                sock.sendto(packet, ("127.0.0.1", physics_port))  # as SIM_JSON.cpp: resend, same frame count
            except OSError:
                break
        if done:
            break
        count += 1
        state = parse_like_ardupilot(line.strip())
        t_us = round(state["timestamp"] * 1e6)
        # the loop's MAVLink: what arrived first, then the streams due
        while (msg := link.recv_match(blocking=False)) is not None:
            kind = msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                if msg.type_mask & 0b11000111 == 0b11000111:
                    record["no_command_seen"] += 1
                record["setpoints"].append([msg.time_boot_ms, count, msg.type_mask, msg.thrust,
                                            msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
                if pending_imu is not None and msg.time_boot_ms == pending_imu[0] // 1000:
                    record["answered_in_time" if pending_imu[1] == count else "answered_late"] += 1
                    pending_imu = None
            elif kind == "COMMAND_LONG":
                if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    intervals[int(msg.param1)] = int(msg.param2)
                    next_due[int(msg.param1)] = t_us
                    record["streams_asked_us"] = record["streams_asked_us"] or t_us
                elif msg.command == mav.MAV_CMD_DO_SET_MODE:
                    mode = int(msg.param2)
                elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = msg.param1 == 1
                link.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED)
        if t_us >= next_heartbeat_us:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            link.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, mav.MAV_STATE_STANDBY)
            next_heartbeat_us += 1_000_000
        gx, gy, gz = state["gyro"]
        ax, ay, az = state["accel_body"]
        for message, every in intervals.items():
            if every <= 0 or t_us < next_due[message]:
                continue
            next_due[message] += every
            if message == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
                if pending_imu is not None:  # the one before got no setpoint at all
                    record["unanswered_us"].append(pending_imu[0])
                link.mav.highres_imu_send(t_us, ax, ay, az, gx, gy, gz, 0, 0, 0, 1013.0, 0, 0, 25.0, 0x3F)
                pending_imu = (t_us, count + 1)  # its answer is due before the next physics line
                record["imu_sent"] += 1
            elif message == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                q = state["quaternion"]
                link.mav.attitude_quaternion_send(t_us // 1000, *q, gx, gy, gz)
    Path("standin.json").write_text(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
