"""``ibvs-companion``: the IBVS daemon next to a flight controller.

Inputs: camera frames on Zenoh (``<ns>/camera/image``: raw, JPEG or ROS 2
CDR), optionally intrinsics on ``<ns>/camera/info``; HEARTBEAT, ATTITUDE,
ATTITUDE_QUATERNION, HIGHRES_IMU, CAMERA_TRIGGER, COMMAND_ACK over MAVLink.
Outputs: SET_ATTITUDE_TARGET (rates + thrust) or SET_ACTUATOR_CONTROL_TARGET
(torque + thrust), one per HIGHRES_IMU sample, stamped with its time; a 1 Hz
HEARTBEAT as an onboard controller (type 18, autopilot 8, component 191);
STATUSTEXT on every state change; each frame's features as JSON on
``<ns>/companion/features`` (``stamp_ns``, ``s``, normalized ``points``, or
``rejected`` with the reason). Logs go to stderr as ``key=value`` lines.

Frames are decoded and measured in Zenoh's callback thread; the control step
runs in the main thread on each IMU sample with the latest features held.

Exit codes: 0 stopped by SIGINT/SIGTERM (LAND requested if flying) or
``teach`` done; 2 bad configuration or arguments; 3 an endpoint could not be
opened; 4 ``teach`` saw no valid frame in time.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import select
import signal
import sys
import threading
import time
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from companion.config import CompanionConfig, load_companion_config
from companion.controller import virtual_spring_control
from companion.detection import BlobDetector
from companion.gravity import ComplementaryGravity, gravity_from_attitude
from companion.image_wire import CameraInfo, FrameError, decode_frame
from companion.level import FeatureRateFilter, damped_features, level_features, level_jacobian
from companion.mavlink_frames import frd_to_flu, quat_ned_frd_to_enu_flu
from companion.mavlink_io import load_signing_key, mavutil, open_link
from companion.moments import DegeneratePointSet, Moments, features_from_moments
from companion.setpoints import RateCommand, SetpointMapper
from companion.supervisor import Supervisor
from companion.tomlconfig import ConfigError
from companion.vision import FeatureExtractor, FeatureMeasurement, Intrinsics, Rejected
from companion.zenoh_session import open_session

__all__ = ["main", "Companion", "FeatureStore"]

log = logging.getLogger("ibvs_companion")
mav = mavutil.mavlink
PX4_OFFBOARD_MAIN_MODE = 6


def log_event(event: str, level: int = logging.INFO, **fields) -> None:
    """One greppable line: ``event=NAME key=value ...``."""
    parts = [f"event={event}"] + [f"{k}={v}" for k, v in fields.items()]
    log.log(level, " ".join(parts))


class FeatureStore:
    """The newest measurement from the camera thread, and which frame stamps have been processed."""

    def __init__(self):
        self._cond = threading.Condition()
        self.latest: FeatureMeasurement | None = None
        self.last_rejected = False
        self.processed_stamp_ns = -1
        self.version = 0
        self.counts = Counter()
        self._logged = set()

    def put(self, result: FeatureMeasurement | Rejected) -> None:
        with self._cond:
            if isinstance(result, Rejected):
                self.last_rejected = True
                self.counts["rejected"] += 1
                key = result.reason.split(":")[0]
                if key not in self._logged:
                    self._logged.add(key)
                    log_event("frame_rejected", logging.WARNING, reason=f'"{result.reason}"', note="counted, logged once")
            else:
                self.latest, self.last_rejected = result, False
                self.counts["used"] += 1
                self.version += 1
            self.processed_stamp_ns = max(self.processed_stamp_ns, result.stamp_ns)
            self._cond.notify_all()

    def bad_payload(self, reason: str) -> None:
        with self._cond:
            self.counts["bad_payload"] += 1
            self.last_rejected = True
            if "bad_payload" not in self._logged:
                self._logged.add("bad_payload")
                log_event("frame_rejected", logging.WARNING, reason=f'"{reason}"', note="counted, logged once")

    def wait_processed(self, stamp_ns: int, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.processed_stamp_ns >= stamp_ns, timeout_s)


class Companion:
    """The daemon's shell around the pure core; ``run()`` until ``stop_requested``."""

    def __init__(self, config: CompanionConfig):
        self.config = config
        self.stop_requested = False
        self.store = FeatureStore()
        self.supervisor = Supervisor(config.startup, config.failsafe)
        self.mapper = SetpointMapper(config.output)
        self.gravity_filter = ComplementaryGravity(config.gravity.accel_gain_1_s)
        self.extractor: FeatureExtractor | None = None
        if config.camera.source == "config":
            self.extractor = self._make_extractor(Intrinsics(config.camera.fx_px, config.camera.fy_px,
                                                             config.camera.cx_px, config.camera.cy_px, config.camera.distortion))
        self.s_star = np.array(config.target.s_star, dtype=float)
        self.attitude_q: np.ndarray | None = None
        self.announced_stamp_us = -1
        self._feature_version_seen = 0
        self._feature_fc_time: float | None = None
        self._last_imu_us: int | None = None
        self.counts = Counter()
        self._logged = set()
        self.features_pub = None
        self.rate_filter = FeatureRateFilter(config.level.rate_alpha, config.level.rate_beta)
        self._level_view: tuple[np.ndarray, np.ndarray] | None = None  # damped virtual features, their Jacobian

    def _make_extractor(self, intrinsics: Intrinsics) -> FeatureExtractor:
        c = self.config
        detector = BlobDetector(c.detection.threshold, c.detection.min_area_px, c.detection.max_area_px)
        return FeatureExtractor(intrinsics, detector, c.detection.point_count, c.target.z_star_m, c.target.a_star,
                                np.array(c.camera.offset_flu_m))

    # ---- camera thread ------------------------------------------------------------------
    def on_frame(self, sample) -> None:
        try:
            frame = decode_frame(sample.payload.to_bytes(), self.config.zenoh.encoding)
        except FrameError as exc:
            self.store.bad_payload(str(exc))
            return
        self.counts["frames_received"] += 1
        if self.extractor is None:
            return
        try:
            result = self.extractor.measure(frame.image, frame.stamp_ns)
        except Exception as exc:  # a frame must never take the daemon down
            result = Rejected(f"measurement failed: {exc}", frame.stamp_ns)
        self.store.put(result)
        if self.features_pub is not None:
            self.features_pub.put(json.dumps(
                {"stamp_ns": frame.stamp_ns, "rejected": result.reason} if isinstance(result, Rejected) else
                {"stamp_ns": frame.stamp_ns, "s": result.s.tolist(), "points": result.points.tolist()}).encode())

    def on_info(self, sample) -> None:
        if self.extractor is not None and self.config.camera.source == "config":
            return
        try:
            info = CameraInfo.from_json(sample.payload.to_bytes())
        except FrameError as exc:
            self._once("bad_info", f"camera info ignored: {exc}")
            return
        intrinsics = Intrinsics(info.fx, info.fy, info.cx, info.cy, tuple(info.d))
        if self.extractor is None or self.extractor.intrinsics != intrinsics:
            self.extractor = self._make_extractor(intrinsics)
            log_event("camera_info", fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy, d=list(info.d))

    def _once(self, key: str, message: str) -> None:
        self.counts[key] += 1
        if key not in self._logged:
            self._logged.add(key)
            log_event(key, logging.WARNING, reason=f'"{message}"', note="counted, logged once")

    # ---- MAVLink -----------------------------------------------------------------------------
    def _statustext(self, link, text: str) -> None:
        link.mav.statustext_send(mav.MAV_SEVERITY_INFO, f"ibvs: {text}"[:50].encode())

    def _request(self, link, what: str) -> None:
        c = self.config.mavlink
        if what == "offboard":
            link.mav.command_long_send(c.target_system, c.target_component, mav.MAV_CMD_DO_SET_MODE, 0,
                                       mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD_MAIN_MODE, 0, 0, 0, 0, 0)
        elif what == "arm":
            link.mav.command_long_send(c.target_system, c.target_component, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        elif what == "land":
            link.mav.command_long_send(c.target_system, c.target_component, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        log_event("request", what=what)

    def _on_ack(self, msg) -> None:
        what = {mav.MAV_CMD_DO_SET_MODE: "offboard", mav.MAV_CMD_COMPONENT_ARM_DISARM: "arm", mav.MAV_CMD_NAV_LAND: "land"}.get(msg.command)
        if what is None:
            return
        accepted = msg.result == mav.MAV_RESULT_ACCEPTED
        log_event("ack", what=what, result=msg.result)
        self.supervisor.on_ack(what, accepted, (self._last_imu_us or 0) * 1e-6)

    def _gravity(self, gyro_flu: np.ndarray, accel_flu: np.ndarray, dt_s: float) -> np.ndarray | None:
        if self.config.gravity.source == "complementary":
            return self.gravity_filter.update(gyro_flu, accel_flu, dt_s)
        if self.attitude_q is None:
            return None
        return gravity_from_attitude(quat_ned_frd_to_enu_flu(self.attitude_q))

    def _control_step(self, link, msg) -> None:
        """One step per HIGHRES_IMU sample: decide, compute, send."""
        t_us = int(msg.time_usec)
        if self._last_imu_us is not None and t_us < self._last_imu_us - 1_000_000:
            log_event("fcu_clock_reset", logging.WARNING, before_us=self._last_imu_us, now_us=t_us)
            self._feature_fc_time, self.announced_stamp_us = None, -1
            self.supervisor.on_fcu_restart()
        dt = 0.001 if self._last_imu_us is None or t_us <= self._last_imu_us else (t_us - self._last_imu_us) * 1e-6
        self._last_imu_us = t_us
        if self.config.clock.lockstep and 0 <= self.announced_stamp_us <= t_us:
            if not self.store.wait_processed(self.announced_stamp_us * 1000, self.config.clock.frame_wait_s):
                self._once("frame_wait_timeout", f"frame of t={self.announced_stamp_us} us not processed in time")
        fc_time = t_us * 1e-6
        gyro = frd_to_flu(np.array([msg.xgyro, msg.ygyro, msg.zgyro]))
        accel = frd_to_flu(np.array([msg.xacc, msg.yacc, msg.zacc]))
        y = self._gravity(gyro, accel, dt)
        rejected = self.store.last_rejected
        if self.store.version != self._feature_version_seen:
            self._feature_version_seen = self.store.version
            self._feature_fc_time = fc_time
            if self.config.level.enabled:
                rejected = not self._update_level_view(y, fc_time) or rejected
        age = None if self._feature_fc_time is None else fc_time - self._feature_fc_time
        decision = self.supervisor.tick(fc_time, age, rejected)
        for what in decision.requests:
            self._request(link, what)
        self._report_transitions(link)
        if decision.output == "none":
            return
        features = self.store.latest
        if y is None or features is None:
            self._once("no_attitude", "no attitude yet: no output")
            return
        s, P = features.s, features.jacobian
        if self.config.level.enabled and self._level_view is not None:
            s, P = self._level_view[0], level_jacobian(self._level_view[1], y)
        if decision.output == "hold":
            s = self.s_star
        out = virtual_spring_control(s, P, self.s_star, y, gyro, self.config.controller)
        if not (math.isfinite(out.thrust_n) and np.all(np.isfinite(out.torque_nm)) and np.all(np.isfinite(gyro))):
            self._once("nan_output", "non-finite controller input or output: nothing sent")
            return
        command = self.mapper.map(out.thrust_n, out.torque_nm, gyro)
        c = self.config.mavlink
        if isinstance(command, RateCommand):
            link.mav.set_attitude_target_send(t_us // 1000, c.target_system, c.target_component, 128, [1.0, 0.0, 0.0, 0.0],
                                              *command.rates_frd_rad_s, command.thrust_norm)
        else:
            controls = [*command.torque_frd_norm, command.thrust_norm, 0.0, 0.0, 0.0, 0.0]
            link.mav.set_actuator_control_target_send(t_us, 0, c.target_system, c.target_component, controls)
        self.counts["setpoints_sent"] += 1
        self.counts[f"output_{decision.output}"] += 1

    def _update_level_view(self, y: np.ndarray | None, fc_time: float) -> bool:
        """Level mode: the newest frame's points in the gravity-aligned camera, rate-damped."""
        features = self.store.latest
        if y is None or features is None:
            return False
        c = self.config
        try:
            s, P = level_features(features.points, y, c.target.z_star_m, c.target.a_star, np.array(c.camera.offset_flu_m))
        except DegeneratePointSet as exc:
            self._once("level_rejected", f"gravity-aligned points degenerate: {exc}")
            return False
        self._level_view = (damped_features(s, self.rate_filter.update(s, features.stamp_ns * 1e-9), c.level), P)
        return True

    def _report_transitions(self, link) -> None:
        for old, new, why in self.supervisor.drain_transitions():
            log_event("state", **{"from": old, "to": new, "why": f'"{why}"'})
            self._statustext(link, f"{new}: {why}")

    def _handle(self, link, msg, now_wall: float) -> None:
        kind = msg.get_type()
        c = self.config.mavlink
        if kind == "BAD_DATA":
            self._once("bad_mavlink", getattr(msg, "reason", "bad data"))
            return
        if msg.get_srcSystem() != c.target_system or msg.get_srcComponent() != c.target_component:
            return
        if kind == "HEARTBEAT":
            self.supervisor.on_fcu_heartbeat(now_wall)
        elif kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4])
            if np.all(np.isfinite(q)) and abs(float(q @ q) - 1.0) < 1e-3:
                self.attitude_q = q
            else:
                self._once("bad_attitude", "non-unit or non-finite attitude quaternion ignored")
        elif kind == "CAMERA_TRIGGER":
            self.announced_stamp_us = int(msg.time_usec)
        elif kind == "COMMAND_ACK":
            self._on_ack(msg)
        elif kind == "HIGHRES_IMU":
            self._control_step(link, msg)

    def run(self) -> int:
        c = self.config
        key = load_signing_key(c.mavlink.signing_key_file) if c.mavlink.signing_key_file else None
        try:
            session = open_session(c.zenoh.mode, c.zenoh.listen, c.zenoh.connect)
        except Exception as exc:
            log_event("endpoint_error", logging.ERROR, what="zenoh", reason=f'"{exc}"')
            return 3
        try:
            link = open_link(c.mavlink.url, c.mavlink.system_id, c.mavlink.component_id, key)
        except Exception as exc:
            session.close()
            log_event("endpoint_error", logging.ERROR, what="mavlink", reason=f'"{exc}"')
            return 3
        self.features_pub = session.declare_publisher(f"{c.zenoh.namespace.strip('/')}/companion/features")
        session.declare_subscriber(c.zenoh.image, self.on_frame)
        session.declare_subscriber(c.zenoh.info, self.on_info)
        log_event("start", mavlink=c.mavlink.url, zenoh=",".join(c.zenoh.connect + c.zenoh.listen), image=c.zenoh.image,
                  encoding=c.zenoh.encoding, output=c.output.mode, gravity=c.gravity.source, lockstep=c.clock.lockstep)
        next_heartbeat = next_report = 0.0
        try:
            while not self.stop_requested:
                now = time.monotonic()
                if now >= next_heartbeat:
                    link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                    next_heartbeat = now + 1.0
                if now >= next_report:
                    if next_report:
                        self._report()
                    next_report = now + 5.0
                self.supervisor.check_fcu(now)
                self._report_transitions(link)
                fd = getattr(link, "fd", None)
                if fd is not None:
                    select.select([fd], [], [], 0.01)
                else:
                    time.sleep(0.001)
                while True:
                    try:
                        msg = link.recv_msg()
                    except (OSError, ValueError) as exc:
                        self._once("link_error", str(exc))
                        break
                    if msg is None:
                        break
                    try:
                        self._handle(link, msg, time.monotonic())
                    except Exception as exc:  # one bad message must not stop the daemon
                        self._once(f"unhandled_{msg.get_type()}", f"{type(exc).__name__}: {exc}")
        finally:
            for what in self.supervisor.stop():
                self._request(link, what)
            self._report_transitions(link)
            self._report()
            link.close()
            session.close()
            log_event("stop", exit_code=0)
        return 0

    def _report(self) -> None:
        log_event("status", state=self.supervisor.state.value, **dict(self.counts), **{f"frames_{k}": v for k, v in self.store.counts.items()},
                  thrust_saturations=self.mapper.thrust_saturations, torque_saturations=self.mapper.torque_saturations)


# ---- teach ---------------------------------------------------------------------------------
def teach(config: CompanionConfig, out: Path, frames: int, timeout_s: float) -> int:
    """Record ``s*`` from the current view (mean over ``frames`` valid frames) into ``out`` (TOML)."""
    c = config
    intrinsics = Intrinsics(c.camera.fx_px, c.camera.fy_px, c.camera.cx_px, c.camera.cy_px, c.camera.distortion)
    detector = BlobDetector(c.detection.threshold, c.detection.min_area_px, c.detection.max_area_px)
    areas, views = [], []
    done = threading.Event()

    def on_frame(sample):
        if done.is_set():
            return
        try:
            frame = decode_frame(sample.payload.to_bytes(), c.zenoh.encoding)
        except FrameError:
            return
        pts = intrinsics.normalize(detector.detect(frame.image))
        if len(pts) != c.detection.point_count:
            return
        m = Moments.from_points(pts)
        areas.append(m.a)
        views.append(m)
        if len(views) >= frames:
            done.set()

    with open_session(c.zenoh.mode, c.zenoh.listen, c.zenoh.connect) as session:
        session.declare_subscriber(c.zenoh.image, on_frame)
        done.wait(timeout_s)
    if len(views) < frames:
        log_event("teach_failed", logging.ERROR, reason=f'"{len(views)} valid frames of {frames} in {timeout_s:g} s"')
        return 4
    a_star = float(np.mean(areas))
    s_star = np.mean([features_from_moments(m, c.target.z_star_m, a_star) for m in views], axis=0)
    stamp = datetime.now(timezone.utc).isoformat(timespec="seconds")
    out.write_text(
        f"# taught by ibvs-companion teach at {stamp} from {frames} frames of {c.zenoh.image}\n"
        "[target]\n"
        f"s_star = [{', '.join(f'{v:.9g}' for v in s_star)}]\n"
        f"z_star_m = {c.target.z_star_m:.9g}\n"
        f"a_star = {a_star:.9g}\n"
    )
    log_event("taught", out=str(out), s_star=list(np.round(s_star, 6)), a_star=round(a_star, 6))
    return 0


# ---- command line ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ibvs-companion", description="Virtual-spring IBVS companion daemon.")
    parser.add_argument("--config", help="companion TOML (default: built-in defaults)")
    parser.add_argument("--mavlink", help="pymavlink URL of the flight controller (e.g. udpout:127.0.0.1:14540, /dev/ttyACM0,921600)")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT")
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT")
    parser.add_argument("--zenoh-mode", choices=["peer", "client", "router"])
    parser.add_argument("--namespace")
    parser.add_argument("--encoding", choices=["raw", "jpeg", "ros2"], help="camera payload encoding")
    parser.add_argument("--output-mode", choices=["rates", "torque"])
    parser.add_argument("--gravity", choices=["attitude", "complementary"])
    parser.add_argument("--controller", choices=["paper", "level"], help="control law (default: the config's)")
    parser.add_argument("--lockstep", action="store_true", default=None, help="wait for announced frames (SITL lockstep)")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file")
    parser.add_argument("--target", help="taught target file (from 'teach')")
    parser.add_argument("--log-level", default="INFO")
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("run", help="run the daemon (default)")
    t = sub.add_parser("teach", help="record the desired features s* from the current view")
    t.add_argument("--out", required=True, help="file to write ([target] table)")
    t.add_argument("--frames", type=int, default=10)
    t.add_argument("--timeout", type=float, default=15.0)
    return parser


def _overrides(args) -> dict[str, dict]:
    return {
        "mavlink": {"url": args.mavlink, "signing_key_file": args.signing_key},
        "zenoh": {"connect": args.zenoh_connect, "listen": args.zenoh_listen, "mode": args.zenoh_mode,
                  "namespace": args.namespace, "encoding": args.encoding},
        "output": {"mode": args.output_mode},
        "gravity": {"source": args.gravity},
        "clock": {"lockstep": args.lockstep},
        "target": {"file": args.target},
        "level": {"enabled": None if args.controller is None else args.controller == "level"},
    }


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="ts=%(asctime)s level=%(levelname)s logger=%(name)s %(message)s")
    try:
        config = load_companion_config(args.config, overrides=_overrides(args))
        if config.mavlink.signing_key_file:
            load_signing_key(config.mavlink.signing_key_file)
    except (ConfigError, ValueError) as exc:
        log_event("config_error", logging.ERROR, reason=f'"{exc}"')
        return 2
    if args.command == "teach":
        return teach(config, Path(args.out), args.frames, args.timeout)
    companion = Companion(config)

    def on_signal(signum, frame):
        companion.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return companion.run()


if __name__ == "__main__":
    sys.exit(main())
