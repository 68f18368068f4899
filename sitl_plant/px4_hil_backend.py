"""``sitl-plant --physics-backend px4-hil``: the plant's physics, sensors and camera behind a real
PX4 SITL, as its external simulator, in lockstep.

PX4 is the flight controller: it speaks MAVLink with the companion and the ground stations; the
plant speaks only PX4's simulator protocol (:mod:`sitl_plant.px4_hil`) on TCP ``address:port``
(4560), where PX4's ``simulator_mavlink`` connects. One exchange every ``hil_period_s`` (4 ms,
PX4's multicopter rate) of sim time:

1. advance ``hil_period_s / step_s`` physics steps under the rotor thrusts of PX4's last
   HIL_ACTUATOR_CONTROLS (zero before the first), publishing frames, truth and steps on Zenoh as
   the other backends do, stamped in the same clock;
2. send HIL_SENSOR of the new time (its ``time_usec`` is PX4's clock: PX4 cannot run ahead), HIL_GPS
   every ``GPS_PERIOD_S`` (at multiples of it), and HIL_STATE_QUATERNION at the interval PX4 asked for;
3. wait for PX4's HIL_ACTUATOR_CONTROLS. PX4 sends its first only once its output modules have
   run, which takes it a few steps of its clock: until then the plant steps on at the wall clock
   (one exchange per ``hil_period_s``), as PX4's Gazebo plugin does before its first actuator
   message; after it, strictly in lockstep. A COMMAND_LONG is acknowledged (SET_MESSAGE_INTERVAL
   of HIL_STATE_QUATERNION is obeyed); everything else from PX4 is ignored. A message that
   cannot be read is counted and logged once. PX4 silent for ``_RESEND_S`` (wall) in lockstep:
   the sensors are sent again, logged once.

With ``[clock] mode = "realtime"`` (``--clock realtime``) the exchanges are also paced at the
wall clock, for a companion that talks to PX4 directly over UDP, out of the lockstep; in
``lockstep`` mode PX4 and the plant run as fast as they can (and as the companion answers, with
the relay below).

A vehicle held at a case's start pose is released once PX4's rotors carry a tenth of its weight
(armed and spun up), as with ArduPilot's JSON backend.

With ``relay_urls`` (``--relay-fc udpin:127.0.0.1:14540 --relay-companion URL``) the companion is
in the lockstep too: PX4's onboard link goes through :class:`sitl_plant.mavlink_relay.MavlinkRelay`
with the samples from the plant. After PX4's answer for a step, the companion is sent the step's
HIGHRES_IMU and ATTITUDE_QUATERNION (the same IMU sample PX4 got, the case's reported attitude;
FRD, NED), and the next physics steps wait until its setpoint has been taken by PX4 (the relay's
TIMESYNC barrier). PX4 flies it from the next step on, 4 ms later, as it would a setpoint that
came over its offboard link in flight. Two runs then see the same inputs at the same steps,
whatever the host's load; PX4's EKF2 keeps running, but the companion does not fly on it.
"""

from __future__ import annotations

import logging
import math
import select
import time
from contextlib import ExitStack

import numpy as np

from ibvs_common.logs import OnceLog, reason_key
from ibvs_common.mavlink_io import bad_data_reason, mavutil, open_link
from sitl_plant.ardupilot_json import FRAMES, wrench
from sitl_plant.external_step import step_under
from sitl_plant.json_backend import DEFAULT_ROTOR_MAX_N
from sitl_plant.mavlink_relay import MavlinkRelay
from sitl_plant.personality import personality_of
from sitl_plant.plant import Plant
from sitl_plant.px4_hil import hil_gps, hil_sensor, hil_state_quaternion, motor_thrusts
from sitl_plant.telemetry import StepTelemetry

__all__ = ["Px4HilBackend", "HIL_PERIOD_S", "sensor_noise"]

log = logging.getLogger("sitl_plant.px4_hil")
mav = mavutil.mavlink
HIL_PERIOD_S = 0.004
GPS_PERIOD_S = 0.1
_RESEND_S = 1.0
_SIMULATOR = (1, 51)
"""The simulator's MAVLink ids on PX4's simulator link (PX4 reads any)."""


class _Px4Link:
    """PX4's simulator link: the TCP server PX4 connects to, and what PX4 asked of it."""

    def __init__(self, address: str, port: int, rejected: OnceLog):
        self.conn = open_link(f"tcpin:{address}:{port}", *_SIMULATOR, several_clients=False)  # PX4 alone connects to it
        self.rejected = rejected
        self.state_interval_us = 0
        self.connected = False

    def close(self) -> None:
        self.conn.close()

    def wait_controls(self, timeout_s: float):
        """PX4's next HIL_ACTUATOR_CONTROLS, or None after ``timeout_s`` (wall)."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self._next()
            if msg is not None:
                if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                    return msg
                self._handle(msg)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            select.select([self.conn.fd], [], [], min(remaining, 0.05))

    def _next(self):
        try:
            return self.conn.recv_msg()
        except (OSError, ValueError) as exc:
            self.rejected(reason_key(str(exc)), f"simulator link error: {exc}", "rejected_input")
            return None

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = bad_data_reason(str(getattr(msg, "reason", "")))
            self.rejected(reason_key(reason), reason, "rejected_input")
        elif kind == "HEARTBEAT" and not self.connected:
            self.connected = True
            log.info("PX4 connected: autopilot %d, system %d", msg.autopilot, msg.get_srcSystem())
        elif kind == "COMMAND_LONG":
            result = mav.MAV_RESULT_UNSUPPORTED
            if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and int(msg.param1) == mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                interval = msg.param2
                self.state_interval_us = int(interval) if math.isfinite(interval) and interval > 0 else 0
                result = mav.MAV_RESULT_ACCEPTED
            self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


class Px4HilBackend:
    """The serve loop's strategy (:class:`sitl_plant.serve_loop.Backend`) for PX4's simulator link:
    one exchange of sensors for actuator controls per ``hil_period_s`` (module docstring)."""

    def __init__(self, plant: Plant, address: str = "127.0.0.1", port: int = 4560, frame: str = "+",
                 hil_period_s: float = HIL_PERIOD_S, relay_urls: tuple[str, str] | None = None):
        """``relay_urls``: (PX4's onboard link, the companion's side) to relay, keeping the
        companion in the lockstep (module docstring); None: PX4 talks to the companion directly."""
        c = plant.config
        self.plant, self.address, self.port, self.hil_period_s = plant, address, port, hil_period_s
        self.relay_urls, self.relay = relay_urls, None
        self.frames = []  # published since the companion was last given a sample (lockstep relay)
        self.personality = personality_of("px4")
        self.geometry = FRAMES[frame]
        self.max_thrust = c.rotors.max_thrust_n if math.isfinite(c.rotors.max_thrust_n) else DEFAULT_ROTOR_MAX_N
        self.steps = max(1, round(hil_period_s / plant.step_s))
        self.gps_steps = max(self.steps, round(GPS_PERIOD_S / plant.step_s))
        self.origin = (c.gps.origin_lat_deg, c.gps.origin_lon_deg, c.gps.origin_alt_m)
        self.rejected = OnceLog(log)
        self.seed = c.seed  # of the sensor noise PX4's validators need: drawn per step (_send_sensors)
        self.truth_every = max(1, round(1.0 / (c.telemetry.position_rate_hz * plant.step_s)))
        self.thrust, self.torque = 0.0, (0.0, 0.0, 0.0)
        self.exchanges, self.next_state_us, self.next_gps_k = 0, 0, 0
        self.lockstep = False
        self.paced = c.clock.mode == "realtime"
        self.anchor = None  # (wall s, sim s) of the first lockstep exchange: real-time pacing from there

    def open(self, stack: ExitStack) -> None:
        self.px4 = _Px4Link(self.address, self.port, self.rejected)
        stack.callback(self.px4.close)
        if self.relay_urls is not None:
            self.relay = MavlinkRelay(*self.relay_urls, self.plant.config.clock.lockstep_timeout_s, samples_from_plant=True)
            stack.callback(self.relay.close)

    def start(self, camera, stop, report) -> str:
        self.camera = camera
        self._advance()  # the first exchange is one period in, as PX4's Gazebo plugin starts
        relay = f", companion link relayed {' <-> '.join(self.relay_urls)} (lockstep)" if self.relay_urls else ""
        return (f"physics backend px4-hil on tcp {self.address}:{self.port}, frame {self.geometry.name}, rotor max "
                f"{self.max_thrust:.2f} N (f = f_max u), exchange every {self.steps} steps of {self.plant.step_s:.4f} s{relay}")

    def status(self) -> dict:
        return {"released": not self.plant.held}

    def _advance(self) -> None:
        for _ in range(self.steps):
            frame = step_under(self.plant, self.camera, self.thrust, self.torque, self.truth_every, log)
            if frame is not None and self.relay is not None:
                self.frames.append(frame)

    def _companion_step(self) -> None:
        """The lockstep relay's turn: announce the frames, give the companion this step's sample,
        and hold until its answer has been taken by PX4."""
        relay, plant = self.relay, self.plant
        for frame in self.frames:
            relay.announce_frame(frame.stamp_ns // 1000, frame.seq)
        self.frames.clear()
        telemetry = StepTelemetry(plant, self.personality)
        relay.give_sample(plant.fc_time_ms, [telemetry.message("HIGHRES_IMU"), telemetry.message("ATTITUDE_QUATERNION")])
        relay.hold(meanwhile=lambda: self.camera.publish_truth(plant))

    def run_once(self) -> None:
        """One exchange: sensors out, PX4's actuator controls in, the physics steps of one period."""
        plant, px4 = self.plant, self.px4
        if self.paced and self.anchor is not None:
            ahead = (plant.time_s - self.anchor[1]) - (time.perf_counter() - self.anchor[0])
            if ahead > 0:
                time.sleep(ahead)
        send_gps = plant.k >= self.next_gps_k
        _send_sensors(px4, plant, self.origin, send_gps, self.seed)
        if px4.state_interval_us and plant.time_us >= self.next_state_us:
            px4.conn.mav.hil_state_quaternion_send(*hil_state_quaternion(plant.time_us, plant.state, plant.imu_sample.accel_m_s2,
                                                                         self.origin))
            self.next_state_us = plant.time_us + px4.state_interval_us
        if self.lockstep:
            controls = px4.wait_controls(_RESEND_S)
            if controls is None:
                self.rejected("px4_silent", f"PX4 silent for {_RESEND_S:g} s at t={plant.time_s:.3f} s: sensors sent again", "waiting")
                return
        else:  # before PX4's first answer: at the wall clock
            heard = px4.connected
            controls = px4.wait_controls(self.hil_period_s if heard else _RESEND_S)
            if controls is None and not heard:
                return  # nobody there yet (or it just came: these sensors again): time does not move
            if controls is not None:
                self.lockstep, self.anchor = True, (time.perf_counter(), plant.time_s)
                log.info("PX4's first actuator controls at t=%.3f s: lockstep from here%s", plant.time_s,
                         ", paced at the wall clock" if self.paced else "")
        if send_gps:
            self.next_gps_k = (plant.k // self.gps_steps + 1) * self.gps_steps
        if controls is not None:
            rotors = plant.config.rotors
            self.thrust, self.torque = wrench(self.geometry, motor_thrusts(controls.controls, self.max_thrust), rotors.arm_m,
                                              rotors.torque_ratio_m)
        self.exchanges += 1
        if self.relay is not None:
            if self.lockstep:
                self._companion_step()
            else:
                self.relay.poll()
        self._advance()

    def finish(self) -> str:
        relay = ""
        if self.relay is not None:
            r = self.relay
            relay = f" relayed={r.relayed} waits={r.waits} mean_wait_ms={(r.waited_s / r.waits * 1e3 if r.waits else 0.0):.3f}"
        return (f"exchanges={self.exchanges} rejected={dict(self.rejected.counts)} "
                f"touchdowns={self.plant.touchdown_speeds_m_s}{relay}")


def sensor_noise(seed: int, step: int, release_step: int | None) -> np.random.Generator:
    """The generator of :data:`sitl_plant.px4_hil.SENSOR_NOISE` for the plant's ``step``: one
    per step, counted from ``release_step`` once the vehicle has been released (see :func:`_send_sensors`)."""
    return np.random.default_rng((seed, 4560, 0, step) if release_step is None else (seed, 4560, 1, step - release_step))


def _send_sensors(px4: _Px4Link, plant: Plant, origin: tuple[float, float, float], with_gps: bool, seed: int) -> None:
    """HIL_SENSOR (and HIL_GPS) of the plant's step now. The noise is a function of the seed and the
    step (counted from the release once there was one), not of how often the sensors were sent:
    before PX4's first answer the plant sends them again at the same step as often as the wall
    clock has it, and PX4 boots and arms in a different number of steps in each run; a run must
    depend on neither."""
    imu = plant.imu_sample
    rng = sensor_noise(seed, plant.k, plant.release_step)
    px4.conn.mav.hil_sensor_send(*hil_sensor(plant.time_us, imu.gyro_rad_s, imu.accel_m_s2, plant.state, origin[2], rng))
    if with_gps:
        px4.conn.mav.hil_gps_send(*hil_gps(plant.time_us, plant.state, origin))
