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
a step; a malformed one is counted, logged once and ignored.
"""

from __future__ import annotations

import logging
import math
import socket
from contextlib import ExitStack

from ibvs_common.health import StatusFile
from ibvs_common.logs import OnceLog, reason_key
from ibvs_common.zenoh_session import open_session
from sitl_plant.ardupilot_json import FRAMES, decode_servo_packet, rotor_thrusts, sensor_line, wrench
from sitl_plant.config import PlantConfig
from sitl_plant.external_step import step_under
from sitl_plant.plant import Plant

__all__ = ["serve_ardupilot_json", "DEFAULT_ROTOR_MAX_N"]

log = logging.getLogger("sitl_plant.json")
DEFAULT_ROTOR_MAX_N = 6.0
_RECV_TIMEOUT_S = 0.5


def serve_ardupilot_json(config: PlantConfig, stop, camera_factory, address: str = "127.0.0.1", port: int = 9002,
                         frame: str = "+", duration_s: float | None = None, status_file: str | None = None) -> int:
    """Serve ArduPilot's servo packets on UDP ``address:port`` until ``stop.requested`` or
    ``duration_s`` of sim time; ``camera_factory(session, config)`` makes the Zenoh publisher."""
    plant = Plant(config)
    geometry = FRAMES[frame]
    rotors = config.rotors
    max_thrust = rotors.max_thrust_n if math.isfinite(rotors.max_thrust_n) else DEFAULT_ROTOR_MAX_N
    status = StatusFile(status_file, "sitl-plant")
    rejected = OnceLog(log)
    truth_every = max(1, round(1.0 / (config.telemetry.position_rate_hz * plant.step_s)))
    with ExitStack() as stack:
        try:
            session = stack.enter_context(open_session(config.zenoh.mode, config.zenoh.listen, config.zenoh.connect, config.zenoh.config_file))
            sock = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            sock.bind((address, port))
        except Exception as exc:  # zenoh and sockets raise many types for a busy port
            log.error("cannot open endpoints: %s", exc)
            return 3
        sock.settimeout(_RECV_TIMEOUT_S)
        camera = camera_factory(session, config)
        log.info("sitl-plant up: physics backend ardupilot-json on udp %s:%d, frame %s, rotor max %.2f N (f = f_max t^2), "
                 "step %.4f s, zenoh=%s", address, port, geometry.name, max_thrust, plant.step_s, config.zenoh.namespace)
        last_count, reply, peer = None, None, None
        while not stop.requested and (duration_s is None or plant.time_s < duration_s):
            status.update(sim_time_s=round(plant.time_s, 3), released=not plant.held)
            try:
                data, sender = sock.recvfrom(4096)
            except socket.timeout:
                continue
            try:
                packet = decode_servo_packet(data)
            except ValueError as exc:
                rejected(reason_key(str(exc)), str(exc), "rejected_input")
                continue
            if peer is None:
                log.info("ArduPilot connected from %s:%d at %d Hz", *sender, packet.frame_rate_hz)
            peer = sender
            if packet.frame_count == last_count and reply is not None:
                sock.sendto(reply, sender)  # a resend: the same answer, no step
                continue
            if last_count is not None and packet.frame_count < last_count:
                log.warning("ArduPilot's frame count went back (%d -> %d): it restarted", last_count, packet.frame_count)
            last_count = packet.frame_count
            thrust, torque = wrench(geometry, rotor_thrusts(packet.pwm_us, max_thrust), rotors.arm_m, rotors.torque_ratio_m)
            step_under(plant, camera, thrust, torque, truth_every, log)
            reply = sensor_line(plant.time_s, plant.state, plant.imu_sample.gyro_rad_s, plant.imu_sample.accel_m_s2)
            sock.sendto(reply, sender)
        camera.flush_steps()
        log.info("sitl-plant stopping at t=%.3f s: rejected=%s touchdowns=%s", plant.time_s, dict(rejected.counts),
                 plant.touchdown_speeds_m_s)
    return 0
