"""``sitl-plant --physics-backend ardupilot-json``: the plant's physics and camera behind a real
ArduPilot SITL binary (``arducopter --model JSON``), in lockstep with its servo packets.

ArduPilot is the flight controller here: it speaks MAVLink to the companion and
ground stations, and the plant speaks no MAVLink at all. Each servo packet
(:mod:`sitl_plant.ardupilot_json`) is one physics step of ``[clock] step_s``:
the rotors' thrusts from the PWM (ArduCopter's quad '+' or X frame), one
integration step, the JSON state back to the packet's sender. Camera frames,
``<ns>/truth/pose`` and ``<ns>/truth/steps`` go out on Zenoh as in the MAVLink
mode, stamped in the same clock ArduPilot runs on (the JSON timestamps). A
vehicle held at a case's start pose is released once ArduPilot's rotors carry
a tenth of its weight (armed and spun up). A resent packet (same frame count) is answered again without
a step, unless it crossed our answer on the way (it came within 0.5 s of it: a second answer
would be taken for the next step's); a malformed one is counted, logged once and ignored.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from contextlib import ExitStack

from ibvs_common.logs import OnceLog, reason_key
from sitl_plant.ardupilot_json import FRAMES, decode_servo_packet, rotor_thrusts, sensor_line, wrench
from sitl_plant.external_step import step_under
from sitl_plant.mavlink_relay import MavlinkRelay
from sitl_plant.plant import Plant

__all__ = ["ArduPilotJsonBackend", "DEFAULT_ROTOR_MAX_N"]

log = logging.getLogger("sitl_plant.json")
DEFAULT_ROTOR_MAX_N = 6.0
_RECV_TIMEOUT_S = 0.5
_CROSSED_S = 0.5
"""ArduPilot sends a servo packet again after 1 s without an answer; one that arrives sooner after
our answer to it was sent before that answer arrived (the relay held it), and is not answered twice."""


class ArduPilotJsonBackend:
    """The serve loop's strategy (:class:`sitl_plant.serve_loop.Backend`) for ArduPilot's JSON
    interface: one servo packet in, one physics step, the JSON state back."""

    def __init__(self, plant: Plant, address: str = "127.0.0.1", port: int = 9002, frame: str = "+",
                 relay_urls: tuple[str, str] | None = None):
        """``relay_urls``: (ArduPilot's side, the companion's side) of the companion link to
        relay, keeping the companion in the lockstep; None: ArduPilot talks to it directly."""
        self.plant, self.address, self.port, self.relay_urls = plant, address, port, relay_urls
        self.relay: MavlinkRelay | None = None
        self.geometry = FRAMES[frame]
        rotors = plant.config.rotors
        self.max_thrust = rotors.max_thrust_n if math.isfinite(rotors.max_thrust_n) else DEFAULT_ROTOR_MAX_N
        self.rejected = OnceLog(log)
        self.truth_every = max(1, round(1.0 / (plant.config.telemetry.position_rate_hz * plant.step_s)))
        self.last_count, self.reply, self.peer = None, None, None
        self.replied_at = 0.0  # when the last answer went out (perf_counter s)

    def open(self, stack: ExitStack) -> None:
        self.sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
        self.sock.bind((self.address, self.port))
        self.sock.settimeout(_RECV_TIMEOUT_S)
        if self.relay_urls is not None:
            self.relay = MavlinkRelay(*self.relay_urls, self.plant.config.clock.lockstep_timeout_s)
            stack.callback(self.relay.close)

    def start(self, camera, stop, report) -> str:
        self.camera = camera
        relay = f", companion link relayed {' <-> '.join(self.relay_urls)} (lockstep)" if self.relay_urls else ""
        return (f"physics backend ardupilot-json on udp {self.address}:{self.port}, frame {self.geometry.name}, rotor max "
                f"{self.max_thrust:.2f} N (f = f_max t^2), step {self.plant.step_s:.4f} s{relay}")

    def status(self) -> dict:
        return {"released": not self.plant.held}

    def run_once(self) -> None:
        """Wait up to 0.5 s for a servo packet; answer it (a resend: the same answer, no step)."""
        try:
            data, sender = self.sock.recvfrom(4096)
        except socket.timeout:
            return
        try:
            packet = decode_servo_packet(data)
        except ValueError as exc:
            self.rejected(reason_key(str(exc)), str(exc), "rejected_input")
            return
        if self.peer is None:
            log.info("ArduPilot connected from %s:%d at %d Hz", *sender, packet.frame_rate_hz)
        self.peer = sender
        if packet.frame_count == self.last_count and self.reply is not None:
            if time.perf_counter() - self.replied_at >= _CROSSED_S:  # our answer was lost: again
                self.sock.sendto(self.reply, sender)
            return  # else it crossed our answer on the way (sent while the relay held it): answered
        if self.last_count is not None and packet.frame_count < self.last_count:
            log.warning("ArduPilot's frame count went back (%d -> %d): it restarted", self.last_count, packet.frame_count)
        self.last_count = packet.frame_count
        rotors, plant = self.plant.config.rotors, self.plant
        thrust, torque = wrench(self.geometry, rotor_thrusts(packet.pwm_us, self.max_thrust), rotors.arm_m, rotors.torque_ratio_m)
        frame = step_under(plant, self.camera, thrust, torque, self.truth_every, log)
        if self.relay is not None:
            if frame is not None:
                self.relay.announce_frame(frame.stamp_ns // 1000, frame.seq)
            self.relay.hold(meanwhile=lambda: self.camera.publish_truth(plant))
        self.reply = sensor_line(plant.time_s, plant.state, plant.imu_sample.gyro_rad_s, plant.imu_sample.accel_m_s2)
        self.sock.sendto(self.reply, sender)
        self.replied_at = time.perf_counter()

    def finish(self) -> str:
        relay = ""
        if self.relay is not None:
            r = self.relay
            relay = (f" relayed={r.relayed} waits={r.waits} mean_wait_ms="
                     f"{(r.waited_s / r.waits * 1e3 if r.waits else 0.0):.3f}")
        return f"rejected={dict(self.rejected.counts)} touchdowns={self.plant.touchdown_speeds_m_s}{relay}"
