"""Where a camera's frames and intrinsics are on Zenoh, and how they are encoded.

Two families, one interface (:class:`CameraStream`):

* this project's keys: ``<ns>/camera/image`` (``raw`` or ``jpeg`` frames) and ``<ns>/camera/info``
  (JSON intrinsics), :mod:`ibvs_common.topics`;
* a ROS 2 camera over rmw_zenoh (``ros2``): an image topic such as ``/camera/image_raw``
  (``sensor_msgs/msg/Image``) or ``/camera/image_raw/compressed`` (``CompressedImage``) and
  its ``camera_info`` topic (``sensor_msgs/msg/CameraInfo``), :mod:`ibvs_common.ros2_wire`.

Both sides of a stream (the plant or ``ibvs-camera`` publishing, the companion subscribing) build
it from the same settings, so the keys cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ibvs_common import ros2_wire, topics
from ibvs_common.image_wire import (ENCODINGS, ROS_PIXEL_FORMATS, ROS_COMPRESSED_FORMATS, CameraInfo, Frame, camera_info_from_ros, camera_info_to_ros,
                                  decode_frame, decode_ros_image, encode_frame, encode_ros_image)

__all__ = ["CameraStream", "check_stream_settings"]


def check_stream_settings(encoding: str, ros2_domain_id: int = 0, ros2_format: str = "mono8") -> None:
    """A camera stream's settings as a config gives them: ``encoding`` raw | jpeg | ros2, the ROS
    domain id (0-232, ROS_DOMAIN_ID) and, for a publisher, the ROS 2 image format; ValueError naming
    the key otherwise."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}")
    if ros2_format not in ROS_PIXEL_FORMATS + ROS_COMPRESSED_FORMATS:
        raise ValueError(f"ros2_format must be one of {ROS_PIXEL_FORMATS + ROS_COMPRESSED_FORMATS}")
    if not 0 <= ros2_domain_id <= 232:
        raise ValueError("ros2_domain_id must be in 0-232 (ROS_DOMAIN_ID)")


@dataclass(frozen=True)
class CameraStream:
    """``encoding`` raw | jpeg | ros2; the image and info keys (ros2: topics) of one camera."""

    encoding: str
    image: str
    info: str
    domain_id: int = 0
    ros2_format: str = "mono8"

    @classmethod
    def of_namespace(cls, namespace: str, encoding: str, image_key: str = "", info_key: str = "") -> "CameraStream":
        """This project's keys under ``namespace`` (or the given ones)."""
        return cls(encoding, image_key or topics.camera_image(namespace), info_key or topics.camera_info(namespace))

    @classmethod
    def of_ros2_topic(cls, topic: str, domain_id: int = 0, info_topic: str = "", ros2_format: str = "") -> "CameraStream":
        """A ROS 2 camera: ``topic`` carries an Image, or a CompressedImage if it ends in ``/compressed``;
        the intrinsics come from ``info_topic`` (default: image_transport's ``camera_info`` beside it).
        ``ros2_format`` (publishers): the Image encoding or ``jpeg`` / ``png``; it decides the type."""
        if ros2_format in ROS_COMPRESSED_FORMATS and ros2_wire.image_type_of_topic(topic) != ros2_wire.COMPRESSED_IMAGE:
            topic = topic.rstrip("/") + "/compressed"
        compressed = ros2_wire.image_type_of_topic(topic) == ros2_wire.COMPRESSED_IMAGE
        fmt = ros2_format or ("jpeg" if compressed else "mono8")
        if compressed != (fmt in ROS_COMPRESSED_FORMATS):
            raise ValueError(f"ROS 2 topic {topic} carries {'CompressedImage' if compressed else 'Image'}, "
                             f"which format {fmt!r} is not")
        ros2_wire.topic_key(domain_id, topic, ros2_wire.IMAGE)  # the topic name is checked here
        return cls("ros2", topic, info_topic or ros2_wire.camera_info_topic_of(topic), domain_id, fmt)

    @property
    def image_type(self) -> str:
        """The ROS 2 message type of the image topic (ros2 only)."""
        return ros2_wire.image_type_of_topic(self.image)

    def decode(self, payload: bytes) -> Frame:
        """A mono8 frame of ``payload``; :class:`~ibvs_common.image_wire.FrameError` with the reason."""
        if self.encoding == "ros2":
            return decode_ros_image(payload, self.image_type)
        return decode_frame(payload, self.encoding)

    def decode_info(self, payload: bytes) -> CameraInfo:
        return camera_info_from_ros(payload) if self.encoding == "ros2" else CameraInfo.from_json(payload)

    def encode(self, image: np.ndarray, stamp_ns: int, seq: int, jpeg_quality: int = 95) -> bytes:
        """The payload of a mono8 (H, W) or, for ROS 2 formats that keep it, BGR (H, W, 3) image."""
        if self.encoding == "ros2":
            return encode_ros_image(image, stamp_ns, self.ros2_format, jpeg_quality=jpeg_quality)[1]
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        return encode_frame(Frame(image, stamp_ns, seq), self.encoding, jpeg_quality)

    def encode_info(self, info: CameraInfo, stamp_ns: int = 0) -> bytes:
        return camera_info_to_ros(info, stamp_ns) if self.encoding == "ros2" else info.to_json()
