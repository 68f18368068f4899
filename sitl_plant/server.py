"""``sitl-plant``: the plant as a process speaking MAVLink and publishing its camera on Zenoh.

One thread runs the step loop; pymavlink and Zenoh do the I/O. Each step k:

1. if a frame is due, render it, ``put`` it on ``<ns>/camera/image`` and send
   CAMERA_TRIGGER(time_usec = t_k, seq) on MAVLink;
2. send the telemetry due at t_k (HIGHRES_IMU carries time_usec = t_k);
3. wait, handling every incoming message as it arrives:
   * ``realtime``: until the wall clock reaches t_{k+1} (a late loop catches
     up; more than 0.5 s behind, it re-anchors and says so);
   * ``lockstep``: until a setpoint stamped for step k arrives
     (SET_ATTITUDE_TARGET.time_boot_ms = t_k in ms, or
     SET_ACTUATOR_CONTROL_TARGET.time_usec = t_k in us), on the steps that sent
     HIGHRES_IMU on an onboard link (the companion answers each IMU sample; at a
     lower IMU rate the steps between advance at once, the setpoint held). Before the first
     setpoint ever, step 0 is repeated every 0.2 s (telemetry and frame), so a
     companion can start; after that, a step unanswered for 10 ms (wall) has its
     IMU sample (ATTITUDE_QUATERNION, HIGHRES_IMU) sent again, in case it or its
     answer was lost (the companion answers a repeated sample with the setpoint it
     already computed for it), and a wait longer than ``lockstep_timeout_s``
     (wall) falls back to real-time pacing until answers resume (logged). A companion that answers every step after it has
     the frame of that step's CAMERA_TRIGGER makes the run deterministic.
     While the flight controller flies by itself and no setpoint can move the vehicle (AUTO_LAND or
     AUTO_RTL, or disarmed after a flight: the companion asked for LAND, or offboard was lost), a
     step waits for nothing: the run goes on as fast as the plant steps (frames still block on a
     slow subscriber), and waits again once the vehicle is armed in a mode that takes setpoints
     (both logged);
4. advance the plant one step.

Every physics step's truth, command and setpoint goes out in batches on
``<ns>/truth/steps`` (:mod:`sitl_plant.step_record`), at the rate of
``<ns>/truth/pose``. SIGHUP is logged and ignored.

Exit codes: 0 on SIGINT/SIGTERM or --duration reached, 2 bad arguments or
configuration, 3 a port or endpoint could not be opened.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import select
import signal
import sys
import time
from contextlib import ExitStack

import zenoh

from ibvs_common import __version__, ros2_wire, topics
from ibvs_common.health import StatusFile
from ibvs_common.logs import add_verbosity_flags, configure_logging, level_of, log_event
from ibvs_common.image_wire import CameraInfo, ROS_COMPRESSED_FORMATS, ROS_PIXEL_FORMATS
from ibvs_common.ros2_node import Ros2Node
from ibvs_common.signing import signing_of
from ibvs_common.tomlconfig import ConfigError
from ibvs_common.zenoh_session import open_session
from sitl_plant.config import PlantConfig, load_plant_config, with_autopilot_rules
from sitl_plant.mavlink_server import MavlinkServer
from sitl_plant.plant import Plant
from sitl_plant.step_record import encode_rows, step_row

__all__ = ["main", "serve"]

log = logging.getLogger("sitl_plant")
_FIRST_STEP_REPEAT_S = 0.2
_LOCKSTEP_RESEND_S = 0.01
_IDLE_POLL_EVERY = 10
"""Lockstep steps that sent no IMU sample (a control rate below the physics rate) read their links
only every this many steps: the exchanges read them anyway, and an empty read costs as much as a step."""
_REALTIME_MAX_LAG_S = 0.5


class CameraPublisher:
    """Frames and intrinsics (this project's keys under ``<ns>/``, or a ROS 2 camera over
    rmw_zenoh: :class:`~ibvs_common.camera_stream.CameraStream`), ground-truth pose, events, steps."""

    def __init__(self, session: zenoh.Session, config: PlantConfig):
        ns = config.zenoh.namespace.strip("/")
        self.stream = config.frames.stream(ns)
        self.jpeg_quality = config.frames.jpeg_quality
        json_encoding = zenoh.Encoding("application/json")
        # lockstep: a frame is never dropped for a busy link (the companion waits for announced
        # frames); real time: a late frame is worth less than the next, as from a real camera
        congestion = zenoh.CongestionControl.BLOCK if config.clock.mode == "lockstep" else zenoh.CongestionControl.DROP
        self.ros2_node = None
        if self.stream.encoding == "ros2":
            self.ros2_node = Ros2Node(session, "sitl_plant_camera", domain_id=self.stream.domain_id)
            self.image = self.ros2_node.publisher(self.stream.image, self.stream.image_type, congestion_control=congestion)
            self.info = self.ros2_node.publisher(self.stream.info, ros2_wire.CAMERA_INFO, ros2_wire.DEFAULT_QOS)
        else:
            self.image = session.declare_publisher(self.stream.image, encoding=zenoh.Encoding("application/octet-stream"),
                                                   congestion_control=congestion)
            self.info = session.declare_publisher(self.stream.info, encoding=json_encoding)
        self.truth = session.declare_publisher(topics.truth_pose(ns), encoding=json_encoding)
        self.events = session.declare_publisher(topics.plant_events(ns), encoding=json_encoding)
        self.steps = session.declare_publisher(topics.truth_steps(ns), encoding=zenoh.Encoding("application/octet-stream"))
        self.rows: list[list[float]] = []
        cam = config.camera
        self.camera_info = CameraInfo(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px)
        # JSON intrinsics carry no stamp: encoded once; a ROS 2 CameraInfo is stamped with each frame
        self.info_payload = None if self.stream.encoding == "ros2" else self.stream.encode_info(self.camera_info)

    def publish_frame(self, frame) -> None:
        self.image.put(self.stream.encode(frame.image, frame.stamp_ns, frame.seq, self.jpeg_quality))
        self.info.put(self.info_payload or self.stream.encode_info(self.camera_info, frame.stamp_ns))

    def publish_truth(self, plant: Plant) -> None:
        s = plant.state
        self.truth.put(json.dumps({
            "time_us": plant.time_us, "position_enu_m": s.position_m.tolist(), "velocity_enu_m_s": s.velocity_m_s.tolist(),
            "quat_enu_flu": s.quat.tolist(), "omega_flu_rad_s": s.omega_rad_s.tolist(), "armed": plant.fc.armed,
            "mode": plant.fc.mode.value, "on_ground": bool(plant.on_ground), "touchdown_speeds_m_s": plant.touchdown_speeds_m_s,
            "thrust_n": plant.last_thrust_n, "torque_nm": list(map(float, plant.last_torque_nm)),
            "saturated_steps": plant.saturated_steps, "frames_published": plant.frame_seq,
            "setpoints_received": plant.fc.setpoints_received, "failsafe_count": plant.fc.failsafe_count,
            "release_time_us": plant.release_time_us,
        }).encode())

    def record_step(self, row: list[float], batch: int) -> None:
        """Collect a :mod:`sitl_plant.step_record` row; publish every ``batch`` rows."""
        self.rows.append(row)
        if len(self.rows) >= batch:
            self.flush_steps()

    def flush_steps(self) -> None:
        if self.rows:
            self.steps.put(encode_rows(self.rows))
            self.rows = []

    def publish_event(self, time_us: int, text: str) -> None:
        self.events.put(json.dumps({"time_us": time_us, "text": text}).encode())


class StopFlag:
    """Signal handlers only set this flag; the loop checks it."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        self.requested = True


def _wait(server: MavlinkServer, timeout_s: float, idle=lambda: None) -> None:
    """Block up to ``timeout_s`` for input on any link, then handle it; ``idle()`` first (liveness)."""
    idle()
    fds = server.fds()
    if timeout_s > 0 and fds:
        select.select(fds, [], [], timeout_s)
    elif timeout_s > 0:
        time.sleep(min(timeout_s, 0.001))
    server.poll()


class RealtimePacer:
    """Steps at the wall clock: step k ends at ``anchor + (k + 1) dt``; handles input meanwhile."""

    def __init__(self, server: MavlinkServer, step_s: float, stop: StopFlag, idle=lambda: None):
        self.server, self.step_s, self.stop, self.idle = server, step_s, stop, idle
        self.anchor = time.perf_counter()

    def wait_step(self, k: int, republish) -> None:
        deadline = self.anchor + (k + 1) * self.step_s
        lag = time.perf_counter() - deadline
        if lag > _REALTIME_MAX_LAG_S:
            log.warning("realtime: %.2f s behind the wall clock, re-anchoring", lag)
            self.anchor += lag
            deadline += lag
        while not self.stop.requested:
            remaining = deadline - time.perf_counter()
            _wait(self.server, remaining, self.idle)
            if remaining <= 0:
                return


class LockstepPacer:
    """Steps when the setpoint stamped for the step has arrived (see the module docstring)."""

    def __init__(self, server: MavlinkServer, step_s: float, timeout_s: float, stop: StopFlag, idle=lambda: None,
                 setpoints_matter=lambda: True):
        """``setpoints_matter()``: whether a setpoint can move the vehicle now (else no step waits)."""
        self.server, self.step_s, self.timeout_s, self.stop, self.idle = server, step_s, timeout_s, stop, idle
        self.setpoints_matter = setpoints_matter
        self.started = False
        self.free_running = False
        self.flying_itself = False
        self.resent = 0

    def _answered(self, k: int) -> bool:
        return self.server.answered_step is not None and self.server.answered_step >= k

    def wait_step(self, k: int, republish) -> None:
        begin = time.perf_counter()
        if not self.started:
            last, repeat = begin, 0
            while not self.stop.requested and not self._answered(k):
                if time.perf_counter() - last >= _FIRST_STEP_REPEAT_S:
                    repeat += 1
                    republish(repeat)
                    last = time.perf_counter()
                _wait(self.server, 0.01, self.idle)
            self.started = True
            return
        if self.setpoints_matter() == self.flying_itself:
            self.flying_itself = not self.flying_itself
            log.info("lockstep: %s at step %d", "the flight controller flies by itself (no setpoint moves the vehicle): "
                     "stepping without waiting" if self.flying_itself else "setpoints matter again: waiting for them", k)
        if not self.server.imu_sent or self.flying_itself:  # nothing to answer at this step: the last setpoint holds
            if k % _IDLE_POLL_EVERY == 0:  # input waits for the next exchange, or at most this many steps
                self.server.poll()
            return
        deadline = begin + (self.step_s if self.free_running else self.timeout_s)
        resend_at = begin + _LOCKSTEP_RESEND_S
        while not self.stop.requested and not self._answered(k) and self.setpoints_matter():  # LAND asked for meanwhile
            now = time.perf_counter()
            remaining = deadline - now
            if remaining <= 0:
                if not self.free_running:
                    log.warning("lockstep: no setpoint for step %d within %.3f s; real-time pacing until answers resume", k, self.timeout_s)
                    self.free_running = True
                return
            if now >= resend_at and not self.free_running:
                self.server.resend_imu()
                self.resent += 1
                if self.resent == 1:
                    log.info("lockstep: step %d unanswered for %.0f ms, its IMU sample sent again (a packet lost?; counted)",
                             k, _LOCKSTEP_RESEND_S * 1e3)
                resend_at = now + _LOCKSTEP_RESEND_S
            _wait(self.server, min(remaining, max(0.0, resend_at - now)), self.idle)
        if self.free_running and self._answered(k):
            log.info("lockstep: answers resumed at step %d", k)
            self.free_running = False


def serve(config: PlantConfig, stop: StopFlag, duration_s: float | None = None, status_file: str | None = None) -> int:
    """Run the plant until ``stop.requested`` or ``duration_s`` of sim time; ``status_file`` is
    rewritten about once a second while the loop steps (a container's HEALTHCHECK reads it)."""
    config = with_autopilot_rules(config)
    plant = Plant(config)
    status = StatusFile(status_file, "sitl-plant")

    def report() -> None:
        if status.due():
            status.update(sim_time_s=round(plant.time_s, 3), armed=plant.fc.armed, mode=plant.fc.mode.value)

    m = config.mavlink
    signing = signing_of(m.signing_key_file, m.signing_state_file, m.signing_unsigned, "plant")
    truth_every = max(1, round(1.0 / (config.telemetry.position_rate_hz * plant.step_s)))
    with ExitStack() as stack:
        try:
            session = stack.enter_context(open_session(config.zenoh.mode, config.zenoh.listen, config.zenoh.connect, config.zenoh.config_file))
            server = MavlinkServer(config.mavlink.urls, plant, signing, config.mavlink.gcs_urls)
        except Exception as exc:  # zenoh and sockets raise many types for a busy port
            log.error("cannot open endpoints: %s", exc)
            return 3
        stack.callback(server.close)
        camera = CameraPublisher(session, config)
        server.event_listeners.append(camera.publish_event)
        if config.clock.mode == "lockstep":
            pacer = LockstepPacer(server, plant.step_s, config.clock.lockstep_timeout_s, stop, report,
                                  setpoints_matter=plant.setpoints_matter)
        else:
            pacer = RealtimePacer(server, plant.step_s, stop, report)
        log.info("sitl-plant up: autopilot=%s clock=%s mavlink=%s gcs=%s zenoh=%s listen=%s connect=%s case=%s",
                 config.mavlink.autopilot, config.clock.mode, ",".join(config.mavlink.urls), ",".join(config.mavlink.gcs_urls) or "none", config.zenoh.namespace,
                 ",".join(config.zenoh.listen), ",".join(config.zenoh.connect), config.scenario.name or "none")
        while not stop.requested and (duration_s is None or plant.time_s < duration_s):
            frame = plant.render() if plant.frame_due() else None

            def publish(repeat: int = 0, frame=frame, k=plant.k):
                if frame is not None:
                    if repeat:  # the same step again, its frame with fresh noise
                        frame = plant.render(repeat)
                    camera.publish_frame(frame)
                    server.camera_trigger(plant.time_us, frame.seq)
                server.send_step()
                if k % truth_every == 0:
                    camera.publish_truth(plant)

            with server.one_write_per_link():
                publish()
            report()
            pacer.wait_step(plant.k, publish)
            began_s, state = plant.time_s, plant.state
            plant.advance()
            camera.record_step(step_row(began_s, state, plant), truth_every)
        camera.flush_steps()
        server.send_statustexts()
        log.info("sitl-plant stopping at t=%.3f s: setpoints=%d rejected=%s touchdowns=%s",
                 plant.time_s, plant.fc.setpoints_received, dict(server.rejected.counts), plant.touchdown_speeds_m_s)
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl-plant", description="Quadrotor plant speaking MAVLink, camera on Zenoh.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--config", help="plant TOML (default: built-in defaults)")
    parser.add_argument("--case", help="case TOML: world and start pose (default: on the ground below Point A)")
    parser.add_argument("--mavlink", action="append", metavar="URL",
                        help="onboard link (the companion), repeatable; pymavlink URL (udpin:, udpout:, tcpin:, ...); "
                             "default udpout:127.0.0.1:14540")
    gcs = parser.add_mutually_exclusive_group()
    gcs.add_argument("--gcs", action="append", metavar="URL",
                     help="ground-station link at ground-station rates, repeatable; default udpout:127.0.0.1:14550 (QGroundControl)")
    gcs.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    parser.add_argument("--autopilot", choices=["px4", "ardupilot"], help="the flight stack to play (default px4)")
    parser.add_argument("--physics-backend", choices=["mavlink", "ardupilot-json", "px4-hil"], default="mavlink",
                        help="mavlink: the plant is the flight controller (default); ardupilot-json: physics and camera "
                             "behind a real ArduPilot SITL (arducopter --model JSON), which is the flight controller; "
                             "px4-hil: physics, sensors and camera as a real PX4 SITL's external simulator (PX4 connects "
                             "to --hil-port), PX4 the flight controller")
    parser.add_argument("--json-address", default="127.0.0.1", help="ardupilot-json: address to listen on (default 127.0.0.1)")
    parser.add_argument("--json-port", type=int, default=9002, help="ardupilot-json: UDP port ArduPilot sends to (default 9002)")
    parser.add_argument("--hil-address", default="127.0.0.1", help="px4-hil: address to listen on (default 127.0.0.1)")
    parser.add_argument("--hil-port", type=int, default=4560, help="px4-hil: TCP port PX4 connects to (default 4560)")
    parser.add_argument("--frame", choices=["+", "x"], default="+",
                        help="ardupilot-json, px4-hil: the quad frame (ArduCopter's and PX4's motor numbering)")
    parser.add_argument("--clock", choices=["lockstep", "realtime"])
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447, repeatable")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="repeatable")
    parser.add_argument("--zenoh-mode", choices=["peer", "client", "router"])
    parser.add_argument("--namespace", help="Zenoh key prefix (default ibvs)")
    parser.add_argument("--frame-encoding", choices=["raw", "jpeg", "ros2"])
    parser.add_argument("--ros2-format", choices=ROS_PIXEL_FORMATS + ROS_COMPRESSED_FORMATS,
                        help="with --frame-encoding ros2: the Image encoding, or jpeg/png (CompressedImage)")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file")
    parser.add_argument("--duration", type=float, help="stop after this much sim time (s)")
    add_verbosity_flags(parser)
    parser.add_argument("--log-file", help="also append the log lines to this file")
    parser.add_argument("--status-file", help="rewritten about once a second: liveness for a container HEALTHCHECK")
    return parser


def _apply_flags(config: PlantConfig, args) -> PlantConfig:
    if args.mavlink:
        config = dc.replace(config, mavlink=dc.replace(config.mavlink, urls=tuple(args.mavlink)))
    if args.gcs or args.no_gcs:
        config = dc.replace(config, mavlink=dc.replace(config.mavlink, gcs_urls=tuple(args.gcs or ())))
    if args.autopilot:
        config = dc.replace(config, mavlink=dc.replace(config.mavlink, autopilot=args.autopilot))
    if args.signing_key:
        config = dc.replace(config, mavlink=dc.replace(config.mavlink, signing_key_file=args.signing_key))
    if args.clock:
        config = dc.replace(config, clock=dc.replace(config.clock, mode=args.clock))
    z = config.zenoh
    if args.zenoh_listen is not None:
        z = dc.replace(z, listen=tuple(args.zenoh_listen))
    if args.zenoh_connect is not None:
        z = dc.replace(z, connect=tuple(args.zenoh_connect))
    if args.zenoh_mode:
        z = dc.replace(z, mode=args.zenoh_mode)
    if z.mode == "client" and args.zenoh_listen is None:
        z = dc.replace(z, listen=())  # a client only connects
    if args.namespace:
        z = dc.replace(z, namespace=args.namespace)
    config = dc.replace(config, zenoh=z)
    if args.frame_encoding:
        config = dc.replace(config, frames=dc.replace(config.frames, encoding=args.frame_encoding))
    if args.ros2_format:
        config = dc.replace(config, frames=dc.replace(config.frames, ros2_format=args.ros2_format))
    return config


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_logging(level_of(args), args.log_file)
    try:
        config = _apply_flags(load_plant_config(args.config, args.case), args)
        m = config.mavlink
        signing_of(m.signing_key_file, m.signing_state_file, m.signing_unsigned, "plant")  # a bad key or state: exit 2
    except (ConfigError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    stop = StopFlag()
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGHUP, lambda signum, frame: log_event(
        log, "sighup", logging.WARNING, action="ignored", reason="the plant has no reloadable settings; restart it to apply a new config"))
    if args.physics_backend == "ardupilot-json":
        from sitl_plant.json_backend import serve_ardupilot_json

        return serve_ardupilot_json(config, stop, CameraPublisher, args.json_address, args.json_port, args.frame,
                                    args.duration, args.status_file)
    if args.physics_backend == "px4-hil":
        from sitl_plant.px4_hil_backend import serve_px4_hil

        return serve_px4_hil(config, stop, CameraPublisher, args.hil_address, args.hil_port, args.frame, args.duration,
                             args.status_file)
    return serve(config, stop, args.duration, args.status_file)


if __name__ == "__main__":
    sys.exit(main())
