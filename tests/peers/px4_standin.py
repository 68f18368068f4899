"""A scripted stand-in for PX4 SITL's ``bin/px4``: the command line ``ibvs-sitl`` gives PX4
(``-i INSTANCE -d ETC``), its simulator link, and the little of its onboard MAVLink link the
companion needs, threaded as PX4's are: the simulator exchange in one thread, the MAVLink
receiver in another, reading its socket in arrival order.

* Simulator: connects to TCP ``4560 + i``; for each HIL_SENSOR its ``time_usec`` becomes the
  clock, and one HIL_ACTUATOR_CONTROLS answers it (zeros disarmed; armed, the four motors at the
  ``u`` whose 6 N u carries a quarter of 0.9 kg, the paper's cases).
* Onboard link: UDP from ``14580 + i`` to ``14540 + i`` as system 1 component 1 (autopilot 12):
  HEARTBEAT every sim second (PX4's custom mode, OFFBOARD = main mode 6 once asked), DO_SET_MODE
  and ARM ACKed, TIMESYNC requests answered at once with the clock, and HIGHRES_IMU and
  ATTITUDE_QUATERNION streamed every 20 ms of sim time whatever was asked (PX4 streams its own;
  the plant's relay must replace them), carrying a 1 rad/s roll rate no plant sample has.
* The record: for each setpoint, the clock when the receiver read it; for each HIL_SENSOR, whether
  the setpoint answering the step before (stamped with its ms) had been read by then. Written to
  ``standin.json`` in the working directory at SIGTERM (``ibvs-sitl`` ends its children so).
"""

import json
import os
import signal
import socket
import sys
import threading
from pathlib import Path

os.environ["MAVLINK20"] = "1"
sys.path.insert(0, str(Path(__file__).parent))
from pymavlink import mavutil  # noqa: E402

from px4_hil_peer import connect  # noqa: E402

mav = mavutil.mavlink
HOVER_U = 0.9 * 9.81 / 4 / 6.0
OFFBOARD_MAIN = 6
STREAM_US = 20_000
MARK_ROLL_RATE = 1.0
"""The stand-in's own IMU and attitude carry this roll rate (rad/s): the companion must never see it."""


class Standin:
    def __init__(self, instance: int):
        self.onboard = mavutil.mavlink_connection(f"udpout:127.0.0.1:{14540 + instance}", source_system=1,
                                                  source_component=1, dialect="common")
        self.lock = threading.Lock()
        self.clock_us, self.armed, self.main_mode = 0, False, 0
        self.record = {"setpoints": [], "sensors": 0, "answered_in_time": 0, "answered_late": 0, "timesyncs": 0}
        self.answers_read: set[int] = set()  # setpoint stamps (ms) read so far
        self.done = threading.Event()

    def receive(self) -> None:
        """PX4's MAVLink receiver: every message of the onboard link, in order, handled at once."""
        while not self.done.is_set():
            msg = self.onboard.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            with self.lock:
                now_us = self.clock_us
                if kind == "SET_ATTITUDE_TARGET":
                    self.record["setpoints"].append([msg.time_boot_ms, now_us, msg.type_mask, msg.thrust,
                                                     msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
                    self.answers_read.add(msg.time_boot_ms)
                elif kind == "COMMAND_LONG":
                    if msg.command == mav.MAV_CMD_DO_SET_MODE:
                        self.main_mode = int(msg.param2)
                    elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = msg.param1 == 1
                    self.onboard.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED)
                elif kind == "TIMESYNC" and msg.tc1 == 0:
                    self.record["timesyncs"] += 1
                    self.onboard.mav.timesync_send(now_us * 1000, msg.ts1)

    def simulate(self, port: int) -> None:
        """PX4's simulator_mavlink: sensors in, actuator controls out, the onboard streams on the clock."""
        sim = connect(port, timeout_s=30.0)
        sim.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_STANDBY)
        next_heartbeat_us, next_stream_us = 0, 0
        while not self.done.is_set():
            msg = sim.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.2)
            if msg is None:
                continue
            t_us = int(msg.time_usec)
            with self.lock:
                previous_ms = self.clock_us // 1000
                self.clock_us = t_us
                self.record["sensors"] += 1
                if self.armed and self.record["setpoints"]:
                    self.record["answered_in_time" if previous_ms in self.answers_read else "answered_late"] += 1
                u = HOVER_U if self.armed else 0.0
                armed, main_mode = self.armed, self.main_mode
            sim.mav.hil_actuator_controls_send(t_us, [u] * 4 + [0.0] * 12, 129 if armed else 0, 1)
            if t_us >= next_heartbeat_us:
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                self.onboard.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, main_mode << 16,
                                                mav.MAV_STATE_ACTIVE)
                next_heartbeat_us = t_us + 1_000_000
            if t_us >= next_stream_us:
                self.onboard.mav.highres_imu_send(t_us, 0, 0, -9.81, MARK_ROLL_RATE, 0, 0, 0, 0, 0, 1013.0, 0, 0, 25.0, 0x3F)
                self.onboard.mav.attitude_quaternion_send(t_us // 1000, 1, 0, 0, 0, MARK_ROLL_RATE, 0, 0)
                next_stream_us = t_us + STREAM_US


def main(argv: list[str]) -> int:
    instance = int(argv[argv.index("-i") + 1]) if "-i" in argv else 0
    standin = Standin(instance)
    signal.signal(signal.SIGTERM, lambda *_: standin.done.set())
    receiver = threading.Thread(target=standin.receive, daemon=True)
    receiver.start()
    try:
        standin.simulate(4560 + instance)
    except OSError:
        pass  # the plant went away first
    receiver.join(timeout=1.0)
    with standin.lock:
        Path("standin.json").write_text(json.dumps(standin.record))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
