"""A scripted PX4-side peer of the external-simulator interface, as PX4's ``simulator_mavlink``
behaves in lockstep: connect to the simulator's TCP PORT, send a HEARTBEAT (MAV_AUTOPILOT_PX4)
and ask for HIL_STATE_QUATERNION every 5000 us; then, for each HIL_SENSOR, answer one
HIL_ACTUATOR_CONTROLS (the four motors at U, 0..1; ``mode`` armed | custom, ``flags`` 1: lockstep)
stamped with the sensor's ``time_usec``, as PX4's clock follows it.

Usage: ``python px4_hil_peer.py PORT STEPS U``. Prints one JSON object: the steps between sensor
stamps, the HIL_SENSOR of every 0.2 s, every HIL_GPS and HIL_STATE_QUATERNION stamp, the ACK it got.
"""

import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink


def connect(port: int, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=1, source_component=1,
                                              dialect="common", retries=0)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def main() -> int:
    port, steps, u = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    link = connect(port)
    link.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                            mav.MAV_STATE_STANDBY)
    link.mav.command_long_send(0, 0, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                               5000, 0, 0, 0, 0, 0)
    stamps, sensors, gps, states, acks, other = [], [], [], [], [], []
    deadline = time.monotonic() + 120.0
    while len(stamps) < steps and time.monotonic() < deadline:
        msg = link.recv_match(blocking=True, timeout=1.0)
        if msg is None:
            continue
        kind = msg.get_type()
        if kind == "HIL_SENSOR":
            stamps.append(msg.time_usec)
            if msg.time_usec % 200_000 == 0:  # where the plant's 50 Hz truth has a record too
                sensors.append(msg.to_dict())
            link.mav.hil_actuator_controls_send(msg.time_usec, [u] * 4 + [0.0] * 12, 129, 1)
        elif kind == "HIL_GPS":
            gps.append(msg.to_dict())
        elif kind == "HIL_STATE_QUATERNION":
            states.append(msg.time_usec)
        elif kind == "COMMAND_ACK":
            acks.append([msg.command, msg.result])
        else:
            other.append(kind)
    print(json.dumps({"count": len(stamps), "first": stamps[:1], "steps": sorted({b - a for a, b in zip(stamps, stamps[1:])}),
                      "sensors": sensors, "gps": gps, "states": states, "acks": acks, "other": sorted(set(other))}))
    link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
