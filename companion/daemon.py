"""``ibvs-companion``: the IBVS daemon next to a flight controller.

Inputs: camera frames on Zenoh (``<ns>/camera/image``: raw or JPEG, with
intrinsics on ``<ns>/camera/info``; or a ROS 2 camera over rmw_zenoh, an Image or
CompressedImage topic and its CameraInfo: :mod:`ibvs_common.camera_stream`); the flight controller
through an :class:`~companion.fcu_link.FcuLink` (MAVLink: HEARTBEAT,
ATTITUDE_QUATERNION, HIGHRES_IMU, CAMERA_TRIGGER, COMMAND_ACK).
Outputs: one setpoint per IMU sample, stamped with its time (SET_ATTITUDE_TARGET
rates + thrust, or SET_ACTUATOR_CONTROL_TARGET torque + thrust); a 1 Hz
HEARTBEAT as an onboard controller; STATUSTEXT on every state change; each
frame's features as JSON on ``<ns>/companion/features`` (``stamp_ns``, ``s``,
normalized ``points``, or ``rejected`` with the reason). Logs go to stderr as
logfmt lines (:mod:`ibvs_common.logs`).

Frames are decoded and their landmarks found in Zenoh's callback thread; the
control step (:class:`~companion.control_step.ControlStep`, pure) runs in the
main thread on each IMU sample with the newest points held.

SIGHUP is logged and ignored (reloading a config in flight is not safe).

Exit codes: 0 stopped by SIGINT/SIGTERM (LAND requested if flying) or
``teach`` done; 2 bad configuration or arguments; 3 an endpoint could not be
opened; 4 ``teach`` saw no valid frame in time.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from ibvs_common import __version__, ros2_wire, topics
from companion.config import CompanionConfig, load_companion_config
from companion.control_step import ControlStep, ImuSample, StepResult
from companion.fcu_link import Attitude, BadInput, CommandAck, FcuLink, FrameAnnounced, Heartbeat, LoopLatency, MavlinkFcuLink
from ibvs_common.health import StatusFile
from ibvs_common.image_wire import FrameError
from ibvs_common.logs import OnceLog, add_verbosity_flags, configure_logging, level_of, log_event, reason_key
from ibvs_common.mavlink_io import Tlog
from ibvs_common.ros2_node import Ros2Node
from ibvs_common.signing import signing_of
from companion.teach import teach
from ibvs_common.tomlconfig import ConfigError
from companion.vision import FeatureExtractor, Intrinsics, PointMeasurement, Rejected
from ibvs_common.zenoh_session import open_session

__all__ = ["main", "Companion", "FeatureStore"]

log = logging.getLogger("ibvs_companion")
_HEARTBEAT_PERIOD_S = 1.0
_IMU_SILENT_S = 1.0
_REPORT_PERIOD_S = 5.0
_RECEIVE_WAIT_S = 0.01
_ZENOH_CLOSE_S = 2.0
"""How long the daemon waits for its Zenoh session to close before it exits without it
(docker/compose.yaml gives it 5 s from SIGTERM in all)."""
_TIMESYNC_PERIOD_S = 0.5


class FeatureStore:
    """The newest measurement from the camera thread, and which frame stamps have been processed."""

    def __init__(self, once: OnceLog):
        self._cond = threading.Condition()
        self.once = once
        self.latest: PointMeasurement | None = None
        self.last_rejected = False
        self.processed_stamp_ns = -1
        self.version = 0
        self.used = 0

    def put(self, result: PointMeasurement | Rejected) -> None:
        with self._cond:
            if isinstance(result, Rejected):
                self.last_rejected = True
                self.once(reason_key(result.reason, "frame_"), result.reason, "frame_rejected")
            else:
                self.latest, self.last_rejected = result, False
                self.used += 1
                self.version += 1
            self.processed_stamp_ns = max(self.processed_stamp_ns, result.stamp_ns)
            self._cond.notify_all()

    def bad_payload(self, reason: str) -> None:
        with self._cond:
            self.last_rejected = True
            self.once("frame_bad_payload", reason, "frame_rejected")

    def snapshot(self) -> tuple[PointMeasurement | None, bool, int]:
        with self._cond:
            return self.latest, self.last_rejected, self.version

    def wait_processed(self, stamp_ns: int, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.processed_stamp_ns >= stamp_ns, timeout_s)


class Companion:
    """The daemon's shell around :class:`ControlStep`: camera callbacks, FCU events, the main loop."""

    def __init__(self, config: CompanionConfig, status: StatusFile | None = None):
        self.config = config
        self.status = status or StatusFile(None, "ibvs-companion")
        self.stop_requested = False
        self.zenoh_closed = True  # False when its session would not close on the way out
        self.once = OnceLog(log)
        self.store = FeatureStore(self.once)
        self.step = ControlStep(config)
        self.extractor: FeatureExtractor | None = None
        if config.camera.source == "config":
            cam = config.camera
            self.extractor = self._make_extractor(Intrinsics(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.distortion))
        self.attitude_q: np.ndarray | None = None
        self.announced_stamp_us = -1
        self._last_reopen_s = -1e9
        self._last_imu_wall_s: float | None = None
        self._streams_asked_s: float | None = None
        self._timesync_sent_s = -1e9
        self._answered_us: int | None = None
        self._given_up_us = -1
        self._answer = None
        self.repeated_samples = 0
        self.skipped_samples = 0
        self.loop_latency_s: float | None = None
        self.flight_stack = ""
        self.setpoints_sent = 0
        self.frames_received = 0
        self.features_pub = None
        self.camera = config.zenoh.camera_stream

    def _make_extractor(self, intrinsics: Intrinsics) -> FeatureExtractor:
        d = self.config.detection
        return FeatureExtractor(intrinsics, d.detector(), d.point_count)

    # ---- camera thread ------------------------------------------------------------------
    def on_frame(self, sample) -> None:
        try:
            frame = self.camera.decode(sample.payload.to_bytes())
        except FrameError as exc:
            self.store.bad_payload(str(exc))
            return
        self.frames_received += 1
        if self.extractor is None:
            return
        try:
            result = self.extractor.measure(frame.image, frame.stamp_ns)
        except Exception as exc:  # a frame must never take the daemon down
            result = Rejected(f"measurement failed: {exc}", frame.stamp_ns)
        self.store.put(result)
        if isinstance(result, Rejected):
            self._publish_features({"stamp_ns": frame.stamp_ns, "rejected": result.reason})

    def _publish_features(self, message: dict) -> None:
        """Put ``message`` on the features topic; a session closing under the camera thread (the
        daemon is stopping) loses the message, logged once, not the thread."""
        if self.features_pub is None:
            return
        try:
            self.features_pub.put(json.dumps(message).encode())
        except zenoh.ZError as exc:
            self.once("features_not_published", f"features not published: {exc}")

    def on_info(self, sample) -> None:
        if self.extractor is not None and self.config.camera.source == "config":
            return
        try:
            info = self.camera.decode_info(sample.payload.to_bytes())
        except FrameError as exc:
            self.once("bad_camera_info", f"camera info ignored: {exc}")
            return
        intrinsics = Intrinsics(info.fx, info.fy, info.cx, info.cy, tuple(info.d))
        if self.extractor is None or self.extractor.intrinsics != intrinsics:
            self.extractor = self._make_extractor(intrinsics)
            log_event(log, "camera_info", fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy, d=list(info.d))

    # ---- flight controller events (no I/O of their own: the link is passed in) ---------------
    def handle(self, link: FcuLink, event, now_wall_s: float) -> None:
        """React to one event from the flight controller."""
        if not isinstance(event, BadInput):
            self.step.supervisor.on_fcu_input(now_wall_s)
        if isinstance(event, ImuSample):
            self._last_imu_wall_s = now_wall_s
            self._control(link, event)
        elif isinstance(event, Attitude):
            self.attitude_q = event.quat_enu_flu
        elif isinstance(event, Heartbeat):
            if event.stack != self.flight_stack:
                self.flight_stack = event.stack
                log_event(log, "flight_stack", name=event.stack)
            if self._streams_asked_s is None:
                self._ask_streams(link, now_wall_s, "first heartbeat")
            self.step.supervisor.on_fcu_heartbeat(now_wall_s, event.offboard, event.armed, self.step.fc_time_s)
        elif isinstance(event, FrameAnnounced):
            self.announced_stamp_us = event.time_us
        elif isinstance(event, CommandAck):
            log_event(log, "ack", what=event.request, result=event.result)
            self.step.supervisor.on_ack(event.request, event.accepted, 0.0)
        elif isinstance(event, LoopLatency):
            self._on_latency(event.latency_s)
        elif isinstance(event, BadInput):
            self.once(reason_key(event.reason, "bad_fcu_input_"), event.reason)

    def _control(self, link: FcuLink, imu: ImuSample) -> None:
        c = self.config.clock
        if imu.time_us == self._answered_us and self._answer is not None:
            # the FC sent this sample again (lockstep: it or our answer was lost): the same answer
            link.send_setpoint(imu.time_us, self._answer)
            self.repeated_samples += 1
            return
        rate = c.control_rate_hz
        if (rate > 0 and not c.lockstep and self._answered_us is not None
                and 0 <= imu.time_us - self._answered_us < 0.9e6 / rate):  # faster than the control rate
            self.skipped_samples += 1
            return
        if imu.time_us < self.announced_stamp_us - 1_000_000:
            self.announced_stamp_us = -1  # the FC restarted: its old announcements mean nothing
        if c.lockstep and 0 <= self.announced_stamp_us <= imu.time_us and self.announced_stamp_us != self._given_up_us:
            if not self.store.wait_processed(self.announced_stamp_us * 1000, c.frame_wait_s):
                # lost on the way (or very late): wait for it once, not at every step until the next frame
                self._given_up_us = self.announced_stamp_us
                self.once("frame_wait_timeout", f"frame of t={self.announced_stamp_us} us not processed within "
                                                f"{c.frame_wait_s:g} s: going on without it")
        result = self.step.step(imu, self.attitude_q, *self.store.snapshot())
        self._act(link, result, imu.time_us)

    def _act(self, link: FcuLink, result: StepResult, time_us: int) -> None:
        for what in result.requests:
            link.send_request(what)
            log_event(log, "request", what=what)
        self._report_transitions(link, result.transitions)
        if result.problem is not None:
            self.once(*result.problem)
        f = result.new_features
        if f is not None:
            if log.isEnabledFor(logging.DEBUG):
                log_event(log, "features", logging.DEBUG, stamp_ns=f.stamp_ns, s=",".join(f"{v:.5f}" for v in f.s))
            self._publish_features({"stamp_ns": f.stamp_ns, "s": f.s.tolist(), "points": f.points.tolist()})
        self._answered_us, self._answer = time_us, result.command
        if result.command is not None:
            link.send_setpoint(time_us, result.command)
            self.setpoints_sent += 1

    def _on_latency(self, latency_s: float) -> None:
        sup = self.step.supervisor
        fc_time_s = self.step.fc_time_s
        if fc_time_s is None:
            return
        was_slow = sup.slow_link
        sup.on_loop_latency(latency_s, fc_time_s)
        self.loop_latency_s = latency_s
        if sup.slow_link != was_slow:
            bound = self.config.failsafe.max_loop_latency_s
            log_event(log, "loop_latency", logging.WARNING if sup.slow_link else logging.INFO, latency_s=round(latency_s, 4),
                      bound_s=bound, action="hold, then LAND if it lasts" if sup.slow_link else "resume")

    def _ask_streams(self, link: FcuLink, now_wall_s: float, why: str) -> None:
        """SET_MESSAGE_INTERVAL for the streams the control step runs on (where the stack needs it)."""
        self._streams_asked_s = now_wall_s
        link.send_request("streams")
        log_event(log, "request", what="streams", why=why)

    def _report_transitions(self, link: FcuLink, transitions) -> None:
        for old, new, why in transitions:
            log_event(log, "state", **{"from": old, "to": new, "why": why})
            link.send_status(f"ibvs: {new}: {why}")

    def tick(self, link: FcuLink, now_wall_s: float) -> None:
        """Wall-clock duties between events: the FCU heartbeat timeout, and, once the FCU has been
        silent for ``fcu_timeout_s``, reopening the link then and every ``fcu_timeout_s`` after (a
        restarted FCU may sit behind a new address: a host name is resolved again)."""
        sup = self.step.supervisor
        sup.check_fcu(now_wall_s, self.step.fc_time_s)
        if self.step.fc_time_s is not None and now_wall_s - self._timesync_sent_s >= _TIMESYNC_PERIOD_S:
            self._timesync_sent_s = now_wall_s
            link.send_timesync(int(round(self.step.fc_time_s * 1e9)))
        self._report_transitions(link, sup.drain_transitions())
        heard = sup.last_heartbeat_wall_s is not None and now_wall_s - sup.last_heartbeat_wall_s < self.config.failsafe.fcu_timeout_s
        imu_silent = self._last_imu_wall_s is None or now_wall_s - self._last_imu_wall_s > _IMU_SILENT_S
        if heard and imu_silent and self._streams_asked_s is not None and now_wall_s - self._streams_asked_s >= _IMU_SILENT_S:
            self._ask_streams(link, now_wall_s, "FCU heard, IMU stream silent (a restarted FCU forgets its streams)")
        if sup.state.value == "WAIT_FCU" and sup.last_heartbeat_wall_s is not None:
            if now_wall_s - max(sup.last_heartbeat_wall_s, self._last_reopen_s) > self.config.failsafe.fcu_timeout_s:
                self._last_reopen_s = now_wall_s
                try:
                    link.reopen()
                    log_event(log, "link_reopened", reason="FCU silent")
                except OSError as exc:
                    self.once("link_reopen_failed", f"could not reopen the FCU link: {exc}")

    def shutdown(self, link: FcuLink) -> None:
        """Stop: ask for LAND if flying, stop streaming."""
        for what in self.step.supervisor.stop():
            link.send_request(what)
            log_event(log, "request", what=what)
        self._report_transitions(link, self.step.supervisor.drain_transitions())

    # ---- the process ---------------------------------------------------------------------
    def serve(self, link: FcuLink) -> None:
        """The main loop on an open link, until ``stop_requested``; always ends with :meth:`shutdown`."""
        next_heartbeat = next_report = 0.0
        try:
            while not self.stop_requested:
                now = time.monotonic()
                if now >= next_heartbeat:
                    link.send_heartbeat()
                    next_heartbeat = now + _HEARTBEAT_PERIOD_S
                if now >= next_report:
                    if next_report:
                        self.report()
                    next_report = now + _REPORT_PERIOD_S
                self.tick(link, now)
                if self.status.due():
                    self.status.update(state=self.step.supervisor.state.value, setpoints_sent=self.setpoints_sent)
                for event in link.receive(_RECEIVE_WAIT_S):
                    try:
                        self.handle(link, event, time.monotonic())
                    except Exception as exc:  # one bad event must not stop the daemon
                        self.once(f"unhandled_{type(event).__name__}", f"{type(exc).__name__}: {exc}")
        finally:
            self.shutdown(link)
            self.report()

    def run(self, tlog_path: str | None = None) -> int:
        """Open Zenoh and the FCU link (``tlog_path``: log it), serve until stopped; the exit code."""
        c = self.config
        try:
            session = open_session(c.zenoh.mode, c.zenoh.listen, c.zenoh.connect, c.zenoh.config_file)
        except Exception as exc:
            log_event(log, "endpoint_error", logging.ERROR, what="zenoh", reason=str(exc))
            return 3
        try:
            link = MavlinkFcuLink(c.mavlink, Tlog(tlog_path) if tlog_path else None, c.clock.control_rate_hz)
        except Exception as exc:
            session.close()
            log_event(log, "endpoint_error", logging.ERROR, what="mavlink", reason=str(exc))
            return 3
        self.features_pub = session.declare_publisher(topics.companion_features(c.zenoh.namespace))
        ros2_node = None
        if self.camera.encoding == "ros2":  # a ROS 2 node in the graph, as rmw_zenoh shows one
            ros2_node = Ros2Node(session, "ibvs_companion", domain_id=self.camera.domain_id)
            ros2_node.subscribe(self.camera.image, self.camera.image_type, self.on_frame)
            ros2_node.subscribe(self.camera.info, ros2_wire.CAMERA_INFO, self.on_info, ros2_wire.DEFAULT_QOS)
        else:
            session.declare_subscriber(self.camera.image, self.on_frame)
            session.declare_subscriber(self.camera.info, self.on_info)
        log_event(log, "start", version=__version__, mavlink=c.mavlink.url, zenoh=",".join(c.zenoh.connect + c.zenoh.listen),
                  image=self.camera.image, encoding=c.zenoh.encoding, output=c.output.mode, gravity=c.gravity.source,
                  controller="level" if c.level.enabled else "paper", lockstep=c.clock.lockstep)
        try:
            self.serve(link)
        finally:
            link.close()
            if ros2_node is not None:
                ros2_node.close()
            self.zenoh_closed = close_within(session.close, _ZENOH_CLOSE_S)
            if self.zenoh_closed:
                log_event(log, "stop", exit_code=0)
            else:
                log_event(log, "stop", exit_code=0, zenoh=f"session not closed within {_ZENOH_CLOSE_S:g} s "
                          "(a peer gone without closing its link): exiting without it")
        return 0

    def report(self) -> None:
        m = self.step.mapper
        log_event(log, "status", state=self.step.supervisor.state.value, setpoints_sent=self.setpoints_sent,
                  frames_received=self.frames_received, frames_used=self.store.used, **dict(self.step.counts),
                  **{f"bad_{k}": v for k, v in self.once.counts.items()},
                  thrust_saturations=m.thrust_saturations, torque_saturations=m.torque_saturations,
                  loop_latency_s="unknown" if self.loop_latency_s is None else round(self.loop_latency_s, 4),
                  repeated_imu_samples=self.repeated_samples, skipped_imu_samples=self.skipped_samples)


# ---- command line ------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ibvs-companion", description="Virtual-spring IBVS companion daemon.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--config", help="companion TOML (default: built-in defaults)")
    parser.add_argument("--mavlink", help="pymavlink URL of the flight controller (e.g. udpout:127.0.0.1:14540, /dev/ttyACM0,921600)")
    parser.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT")
    parser.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT")
    parser.add_argument("--zenoh-mode", choices=["peer", "client", "router"])
    parser.add_argument("--namespace")
    parser.add_argument("--encoding", choices=["raw", "jpeg", "ros2"], help="camera payload encoding")
    parser.add_argument("--ros2-topic", metavar="TOPIC", help="take frames from this ROS 2 image topic over rmw_zenoh "
                        "(e.g. /camera/image_raw, /camera/image_raw/compressed); implies --encoding ros2")
    parser.add_argument("--ros2-domain-id", type=int, metavar="N", help="ROS_DOMAIN_ID of that topic (default 0)")
    parser.add_argument("--output-mode", choices=["rates", "torque"])
    parser.add_argument("--gravity", choices=["attitude", "complementary"])
    parser.add_argument("--controller", choices=["paper", "level"], help="control law (default: the config's)")
    parser.add_argument("--lockstep", action="store_true", default=None, help="wait for announced frames (SITL lockstep)")
    parser.add_argument("--signing-key", help="MAVLink 2 signing key file")
    parser.add_argument("--target", help="taught target file (from 'teach')")
    add_verbosity_flags(parser)
    parser.add_argument("--tlog", help="append a MAVLink log (.tlog) of the flight-controller link, both directions, to this file")
    parser.add_argument("--log-file", help="also append the log lines to this file")
    parser.add_argument("--status-file", help="rewritten about once a second: liveness for a container HEALTHCHECK")
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("run", help="run the daemon (default)")
    t = sub.add_parser("teach", help="record the desired features s* from the current view")
    t.add_argument("--out", required=True, help="file to write ([target] table)")
    t.add_argument("--frames", type=_positive_int, default=10, help="frames to average (>= 1)")
    t.add_argument("--timeout", type=float, default=15.0)
    return parser


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _overrides(args) -> dict[str, dict]:
    return {
        "mavlink": {"url": args.mavlink, "signing_key_file": args.signing_key},
        "zenoh": {"connect": args.zenoh_connect, "listen": args.zenoh_listen, "mode": args.zenoh_mode,
                  "namespace": args.namespace, "encoding": "ros2" if args.ros2_topic else args.encoding,
                  "ros2_topic": args.ros2_topic, "ros2_domain_id": args.ros2_domain_id},
        "output": {"mode": args.output_mode},
        "gravity": {"source": args.gravity},
        "clock": {"lockstep": args.lockstep},
        "target": {"file": args.target},
        "level": {"enabled": None if args.controller is None else args.controller == "level"},
    }


def close_within(close, timeout_s: float) -> bool:
    """Call ``close()`` in a thread of its own; False if it has not returned within ``timeout_s``.
    A Zenoh session closing towards a peer that vanished without a word (a container removed)
    waits for that link to time out, past a container's stop grace period."""
    done = threading.Thread(target=close, name="zenoh-close", daemon=True)
    done.start()
    done.join(timeout_s)
    return not done.is_alive()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_logging(level_of(args), args.log_file)
    try:
        config = load_companion_config(args.config, overrides=_overrides(args))
        m = config.mavlink
        signing_of(m.signing_key_file, m.signing_state_file, m.signing_unsigned, "companion")  # a bad key or state: exit 2
    except (ConfigError, ValueError) as exc:
        log_event(log, "config_error", logging.ERROR, reason=str(exc))
        return 2
    if args.command == "teach":
        return teach(config, Path(args.out), args.frames, args.timeout)
    companion = Companion(config, StatusFile(args.status_file, "ibvs-companion"))

    def on_signal(signum, frame):
        companion.stop_requested = True

    def on_hangup(signum, frame):
        log_event(log, "sighup", logging.WARNING, action="ignored",
                  reason="reloading the configuration in flight is not safe; restart the daemon to apply a new one")

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    signal.signal(signal.SIGHUP, on_hangup)
    code = companion.run(args.tlog)
    if not companion.zenoh_closed:  # its runtime would hang the interpreter's exit too
        logging.shutdown()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
