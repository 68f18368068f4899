"""``ibvs-camera``: publish a real camera, a video file or an image folder for the companion.

    ibvs-camera /dev/video0 --calibration cam.yaml --zenoh-listen tcp/127.0.0.1:7447
    ibvs-camera flight.mkv --loop --encoding ros2 --ros2-topic /camera/image_raw --ros2-format bgr8

Frames go out on the companion's keys (``raw`` or ``jpeg`` on ``<ns>/camera/image``, intrinsics as
JSON on ``<ns>/camera/info``) or as a ROS 2 camera over rmw_zenoh (``ros2``: Image or, with
``--ros2-format jpeg|png``, CompressedImage, and CameraInfo), see :mod:`ibvs_common.camera_stream`.
The intrinsics and lens distortion come from ``--calibration`` (OpenCV or ROS YAML,
:mod:`companion.calibration`); the companion undistorts the landmark points with them. Without a
calibration no intrinsics are published and the companion uses its own ``[camera]`` table.

Stamps are this computer's ``CLOCK_MONOTONIC`` at capture (ns), as V4L2 stamps: the companion
places them on the flight controller's clock with ``[clock] frame_stamps = "companion"``.
Files and folders are paced at ``--fps`` (default: the file's rate, 30 for a folder; 0 = as fast as
read), devices at their own rate. Exit codes: 0 the source ended or ``--count`` frames went out,
or stopped by SIGINT/SIGTERM; 2 bad arguments or calibration; 3 the source or Zenoh could not be
opened.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

import cv2
import numpy as np

from ibvs_common import __version__, ros2_wire
from companion.calibration import CalibrationError, load_calibration
from ibvs_common.camera_stream import CameraStream
from ibvs_common.image_wire import ENCODINGS, ROS_COMPRESSED_FORMATS, ROS_PIXEL_FORMATS, FrameError
from ibvs_common.logs import OnceLog, add_verbosity_flags, configure_logging, level_of, log_event
from ibvs_common.process import StopFlag, install_signals
from ibvs_common.ros2_node import Ros2Node
from companion.video_source import SourceError, VideoSource
from ibvs_common.zenoh_session import open_session

__all__ = ["main"]

log = logging.getLogger("ibvs_camera")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ibvs-camera", description="Publish camera frames and intrinsics for ibvs-companion.")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    p.add_argument("source", help="V4L2 device (0, /dev/video0), GStreamer pipeline (with '!'), video file or image folder")
    p.add_argument("--calibration", help="OpenCV or ROS calibration YAML: intrinsics and distortion to publish")
    p.add_argument("--encoding", choices=ENCODINGS, default="raw", help="raw | jpeg on <ns>/camera/image, or ros2 (rmw_zenoh)")
    p.add_argument("--jpeg-quality", type=_bounded(int, 1, 100), default=95, help="1-100 (default 95)")
    p.add_argument("--namespace", default="ibvs", help="key prefix of raw / jpeg frames (default ibvs)")
    p.add_argument("--ros2-topic", default="/camera/image_raw", help="ros2: the image topic (default /camera/image_raw)")
    p.add_argument("--ros2-format", choices=ROS_PIXEL_FORMATS + ROS_COMPRESSED_FORMATS, default="mono8",
                   help="ros2: the Image encoding, or jpeg / png for a CompressedImage on <topic>/compressed")
    p.add_argument("--ros2-domain-id", type=int, default=0)
    p.add_argument("--fps", type=_bounded(float, 0, 1000), help="pace of files and folders (default: the file's, 30 for a folder; 0: unpaced)")
    p.add_argument("--loop", action="store_true", help="start a file or folder over at its end")
    p.add_argument("--count", type=_bounded(int, 0, 2**63), default=0, help="stop after this many frames (0: never)")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", default=[])
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", default=[])
    p.add_argument("--zenoh-mode", choices=["peer", "client", "router"], default="peer")
    add_verbosity_flags(p)
    return p


def _bounded(kind, low, high):
    """An argparse type: a ``kind`` number in [low, high] (NaN and inf refused)."""
    def parse(text: str):
        value = kind(text)
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"must be in {low:g}-{high:g}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def _sleep_until(deadline_s: float, stop: StopFlag) -> None:
    """Sleep until ``deadline_s`` (monotonic) in short naps, so SIGTERM is honoured within 0.1 s."""
    while not stop.requested:
        left = deadline_s - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.1))


def _stream(args) -> CameraStream:
    if args.encoding == "ros2":
        return CameraStream.of_ros2_topic(args.ros2_topic, args.ros2_domain_id, ros2_format=args.ros2_format)
    return CameraStream.of_namespace(args.namespace, args.encoding)


def _eight_bit(image: np.ndarray) -> np.ndarray:
    """A frame as mono8 (H, W) or BGR (H, W, 3): 16-bit scaled down, alpha dropped."""
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(np.iinfo(image.dtype).max), 1.0)) \
            if np.issubdtype(image.dtype, np.integer) else np.clip(image * 255.0, 0, 255).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    return image


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    configure_logging(level_of(args))
    try:
        stream = _stream(args)
        info = load_calibration(args.calibration) if args.calibration else None
    except (ValueError, CalibrationError) as exc:
        log_event(log, "config_error", logging.ERROR, reason=str(exc))
        return 2
    source = VideoSource(args.source, args.loop)
    fps = args.fps if args.fps is not None else (source.fps() or 30.0)
    period_s = 0.0 if source.live or fps <= 0 else 1.0 / fps
    stop = StopFlag()
    install_signals(stop, log, "the camera has no reloadable settings; restart it to apply new ones")
    try:
        session = open_session(args.zenoh_mode, args.zenoh_listen, args.zenoh_connect)
    except Exception as exc:
        log_event(log, "endpoint_error", logging.ERROR, what="zenoh", reason=str(exc))
        return 3
    once = OnceLog(log)
    sent = 0
    try:
        if stream.encoding == "ros2":
            node = Ros2Node(session, "ibvs_camera", domain_id=stream.domain_id)
            image_pub = node.publisher(stream.image, stream.image_type)
            info_pub = node.publisher(stream.info, ros2_wire.CAMERA_INFO, ros2_wire.DEFAULT_QOS)
        else:
            image_pub, info_pub = session.declare_publisher(stream.image), session.declare_publisher(stream.info)
        log_event(log, "start", source=args.source, kind=source.kind, image=stream.image, encoding=stream.encoding,
                  calibration=args.calibration or "none", period_s=round(period_s, 4))
        next_s = time.monotonic()
        for raw in source.frames():
            if stop.requested or (args.count and sent >= args.count):
                break
            stamp_ns = time.monotonic_ns()
            image = _eight_bit(raw)
            if info is not None and image.shape[:2] != (info.height, info.width):
                once("size_mismatch", f"frames are {image.shape[1]}x{image.shape[0]} px, the calibration is for "
                                      f"{info.width}x{info.height}: its intrinsics do not fit them")
            try:
                image_pub.put(stream.encode(image, stamp_ns, sent, args.jpeg_quality))
                if info is not None:
                    info_pub.put(stream.encode_info(info, stamp_ns))
            except FrameError as exc:
                once("bad_frame", f"frame {sent} not published: {exc}")
                continue
            sent += 1
            if period_s:
                next_s += period_s
                _sleep_until(next_s, stop)
    except SourceError as exc:
        log_event(log, "source_error", logging.ERROR, reason=str(exc))
        return 3
    finally:
        log_event(log, "stop", frames=sent, **{f"bad_{k}": v for k, v in once.counts.items()})
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
