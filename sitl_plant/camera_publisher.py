"""The plant's Zenoh side: its camera frames and intrinsics, ground truth, events and step records.

Frames go out as this project's keys under ``<ns>/`` (raw or JPEG, intrinsics as JSON) or as a
ROS 2 camera over rmw_zenoh (:class:`~ibvs_common.camera_stream.CameraStream`); in lockstep a
frame is never dropped for a busy link (the companion waits for announced frames), in real time a
late frame is worth less than the next, as from a real camera. Ground truth (``<ns>/truth/pose``,
JSON: ENU position and velocity, ENU <- FLU quaternion, FLU body rates), the flight controller's
events (``<ns>/plant/events``) and every physics step (``<ns>/truth/steps``, batches of
:mod:`sitl_plant.step_record` rows) go on their own keys.
"""

from __future__ import annotations

import json
from collections import deque

import zenoh

from ibvs_common import ros2_wire, topics
from ibvs_common.image_wire import CameraInfo
from ibvs_common.ros2_node import Ros2Node
from sitl_plant.config import PlantConfig
from sitl_plant.plant import Plant
from sitl_plant.step_record import encode_rows

__all__ = ["CameraPublisher"]

RECENT_FRAMES = 16
"""Each truth record carries the stamps of the last this many frames published, beside their count:
how many frames were out by any time can be read off the first record after it, even where Zenoh
dropped records in between (16 frames are 0.27 s at 60 Hz, many truth periods)."""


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
        self.frames_published = 0
        self.recent_stamps_ns: deque[int] = deque(maxlen=RECENT_FRAMES)
        self._last_seq: int | None = None
        cam = config.camera
        self.camera_info = CameraInfo(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px,
                                      cam.distortion_model, cam.distortion)
        # JSON intrinsics carry no stamp: encoded once; a ROS 2 CameraInfo is stamped with each frame
        self.info_payload = None if self.stream.encoding == "ros2" else self.stream.encode_info(self.camera_info)

    def subscribed(self) -> bool:
        """Whether a subscriber on the frames' key is known to this session now (Zenoh's matching
        status): a frame put now reaches it."""
        return self.image.matching_status.matching

    def publish_frame(self, frame) -> None:
        """Frame and intrinsics out; a frame sent again (the lockstep pacer resends a step's frame
        until the companion subscribes) is counted once."""
        self.image.put(self.stream.encode(frame.image, frame.stamp_ns, frame.seq, self.jpeg_quality))
        self.info.put(self.info_payload or self.stream.encode_info(self.camera_info, frame.stamp_ns))
        if frame.seq != self._last_seq:
            self._last_seq = frame.seq
            self.frames_published += 1
            self.recent_stamps_ns.append(frame.stamp_ns)

    def publish_truth(self, plant: Plant) -> None:
        s = plant.state
        self.truth.put(json.dumps({
            "time_us": plant.time_us, "position_enu_m": s.position_m.tolist(), "velocity_enu_m_s": s.velocity_m_s.tolist(),
            "quat_enu_flu": s.quat.tolist(), "omega_flu_rad_s": s.omega_rad_s.tolist(), "armed": plant.fc.armed,
            "mode": plant.fc.mode.value, "on_ground": bool(plant.on_ground), "touchdown_speeds_m_s": plant.touchdown_speeds_m_s,
            "thrust_n": plant.last_thrust_n, "torque_nm": list(map(float, plant.last_torque_nm)),
            "saturated_steps": plant.saturated_steps, "frames_published": self.frames_published,
            "recent_frame_stamps_ns": list(self.recent_stamps_ns),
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
