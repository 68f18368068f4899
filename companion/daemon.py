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

Zenoh's callback only puts each frame's payload in a bounded inbox (two frames, the newest kept:
:mod:`companion.frame_inbox`); a camera thread decodes them and finds their landmarks; the control
step (:class:`~companion.control_step.ControlStep`, pure) runs in the main thread on each IMU
sample with the newest points held.

SIGINT and SIGTERM set a stop flag (:mod:`ibvs_common.process`); SIGHUP is logged and ignored
(reloading a config in flight is not safe).

Exit codes: 0 stopped by SIGINT/SIGTERM (LAND requested if flying) or
``teach`` done; 2 bad configuration or arguments; 3 an endpoint could not be
opened; 4 ``teach`` saw no valid frame in time.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
from contextlib import ExitStack
from pathlib import Path

import zenoh

from companion.config import CompanionConfig, load_companion_config
from companion.fcu_link import MavlinkFcuLink
from companion.fcu_shell import FcuShell
from companion.feature_store import FeatureStore
from companion.frame_inbox import FrameInbox
from companion.teach import teach
from companion.vision import FeatureExtractor, Intrinsics, Rejected, TagExtractor, extractor_for
from ibvs_common import __version__, ros2_wire, topics
from ibvs_common.health import StatusFile
from ibvs_common.image_wire import FrameError
from ibvs_common.logs import OnceLog, add_verbosity_flags, configure_logging, level_of, log_event
from ibvs_common.mavlink_io import Tlog
from ibvs_common.process import StopFlag, install_signals
from ibvs_common.ros2_node import Ros2Node
from ibvs_common.signing import signing_of
from ibvs_common.tomlconfig import ConfigError
from ibvs_common.zenoh_session import open_session

__all__ = ["main", "Companion"]

log = logging.getLogger("ibvs_companion")
_ZENOH_CLOSE_S = 2.0
"""How long the daemon waits for its Zenoh session to close before it exits without it
(docker/compose.yaml gives it 5 s from SIGTERM in all)."""


class Companion:
    """The daemon: its camera half (Zenoh frames -> landmarks -> the :class:`FeatureStore`) and its
    :class:`~companion.fcu_shell.FcuShell` (``self.fcu``) on a MAVLink link."""

    def __init__(self, config: CompanionConfig, status: StatusFile | None = None, stop: StopFlag | None = None):
        self.config = config
        self.zenoh_closed = True  # False when its session would not close on the way out
        self.once = OnceLog(log)
        self.store = FeatureStore(self.once)
        self.fcu = FcuShell(config, self.store, self.once, self._publish_features, status, stop)
        self.extractor: FeatureExtractor | TagExtractor | None = None
        if config.camera.source == "config":
            cam = config.camera
            self.extractor = self._make_extractor(Intrinsics(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.distortion,
                                                                 cam.distortion_model))
        self.frames_received = 0
        self.inbox = FrameInbox()
        self.features_pub = None
        self.tlog: Tlog | None = None
        self.camera = config.zenoh.camera_stream

    def _make_extractor(self, intrinsics: Intrinsics) -> FeatureExtractor | TagExtractor:
        return extractor_for(intrinsics, self.config.detection)

    # ---- camera thread ------------------------------------------------------------------
    def on_frame(self, sample) -> None:
        """Decode and measure one Zenoh sample now (the camera worker does this for each payload)."""
        self.process_frame(sample.payload.to_bytes())

    def _receive_frame(self, sample) -> None:
        """Zenoh's callback: the payload into the bounded inbox, at once (no decoding in Zenoh's thread)."""
        self.inbox.put(sample.payload.to_bytes())

    def _camera_worker(self) -> None:
        while not self.inbox.closed:
            payload = self.inbox.get(0.1)
            if payload is not None:
                self.process_frame(payload)

    def process_frame(self, payload: bytes) -> None:
        try:
            frame = self.camera.decode(payload)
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
        intrinsics = Intrinsics(info.fx, info.fy, info.cx, info.cy, tuple(info.d), info.distortion_model)
        if self.extractor is None or self.extractor.intrinsics != intrinsics:
            self.extractor = self._make_extractor(intrinsics)
            log_event(log, "camera_info", fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy, d=list(info.d))

    # ---- the process ---------------------------------------------------------------------
    def run(self, tlog_path: str | None = None, signing=None) -> int:
        """Open Zenoh and the FCU link (``tlog_path``: log it; ``signing``: the link's signing, else
        read from the config), serve until stopped; the exit code."""
        c = self.config
        with ExitStack() as stack:
            try:
                session = open_session(c.zenoh.mode, c.zenoh.listen, c.zenoh.connect, c.zenoh.config_file)
            except Exception as exc:
                log_event(log, "endpoint_error", logging.ERROR, what="zenoh", reason=str(exc))
                return 3
            stack.callback(self._close_zenoh, session)
            try:
                self.tlog = Tlog(tlog_path) if tlog_path else None
                link = MavlinkFcuLink(c.mavlink, self.tlog, c.clock.control_rate_hz, signing)
            except Exception as exc:
                log_event(log, "endpoint_error", logging.ERROR, what="mavlink", reason=str(exc))
                return 3
            self.features_pub = session.declare_publisher(topics.companion_features(c.zenoh.namespace))
            if self.camera.encoding == "ros2":  # a ROS 2 node in the graph, as rmw_zenoh shows one
                ros2_node = Ros2Node(session, "ibvs_companion", domain_id=self.camera.domain_id)
                stack.callback(ros2_node.close)
                ros2_node.subscribe(self.camera.image, self.camera.image_type, self._receive_frame)
                ros2_node.subscribe(self.camera.info, ros2_wire.CAMERA_INFO, self.on_info, ros2_wire.DEFAULT_QOS)
            else:
                session.declare_subscriber(self.camera.image, self._receive_frame)
                session.declare_subscriber(self.camera.info, self.on_info)
            stack.callback(link.close)
            worker = threading.Thread(target=self._camera_worker, name="camera", daemon=True)
            worker.start()
            stack.callback(worker.join, 2.0)
            stack.callback(self.inbox.close)
            log_event(log, "start", version=__version__, mavlink=c.mavlink.url, zenoh=",".join(c.zenoh.connect + c.zenoh.listen),
                      image=self.camera.image, encoding=c.zenoh.encoding, output=c.output.mode, gravity=c.gravity.source,
                      controller="level" if c.level.enabled else "paper", lockstep=c.clock.lockstep)
            self.fcu.serve(link, self.report)
        if self.zenoh_closed:
            log_event(log, "stop", exit_code=0)
        else:
            log_event(log, "stop", exit_code=0, zenoh=f"session not closed within {_ZENOH_CLOSE_S:g} s "
                      "(a peer gone without closing its link): exiting without it")
        return 0

    def _close_zenoh(self, session) -> None:
        self.zenoh_closed = close_within(session.close, _ZENOH_CLOSE_S)

    def report(self) -> None:
        extra = {"frames_dropped_busy": self.inbox.dropped}
        if self.tlog is not None:
            extra["tlog_records_lost"] = self.tlog.file.dropped
        log_event(log, "status", frames_received=self.frames_received, **self.fcu.report_fields(), **extra)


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
        signing = signing_of(m.signing_key_file, m.signing_state_file, m.signing_unsigned, "companion")  # read once; bad: exit 2
    except (ConfigError, ValueError) as exc:
        log_event(log, "config_error", logging.ERROR, reason=str(exc))
        return 2
    stop = StopFlag()
    if args.command == "teach":
        return teach(config, Path(args.out), args.frames, args.timeout)
    companion = Companion(config, StatusFile(args.status_file, "ibvs-companion"), stop)
    install_signals(stop, log, "reloading the configuration in flight is not safe; restart the daemon to apply a new one")
    code = companion.run(args.tlog, signing)
    if not companion.zenoh_closed:  # its runtime would hang the interpreter's exit too
        logging.shutdown()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
