"""The ROS 2 camera messages against ROS 2 itself: rclpy and the rosidl-generated type support of
sensor_msgs (the ros-rclpy / ros-sensor-msgs wheels, with Fast DDS as their middleware; no
rmw_zenoh wheel exists). ROS 2 serializes our messages to the same CDR bytes, reads our payloads
back field for field, and computes the same RIHS01 hashes that the data keys carry.

Fast CDR leaves alignment padding unwritten (whatever the buffer held), where rosbags writes
zeros: the bytes compare equal everywhere else."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rclpy_serialization = pytest.importorskip("rclpy.serialization", reason="the ros-rclpy wheel ([test] extra) is not installed")
from sensor_msgs.msg import CameraInfo as RosCameraInfo  # noqa: E402
from sensor_msgs.msg import CompressedImage as RosCompressedImage  # noqa: E402
from sensor_msgs.msg import Image as RosImage  # noqa: E402

from ibvs_common import ros2_wire  # noqa: E402
from ibvs_common.image_wire import CameraInfo, camera_info_from_ros, camera_info_to_ros, decode_ros_image, encode_ros_image  # noqa: E402

PEER = Path(__file__).resolve().parent.parent / "peers" / "rclpy_type_hashes.py"


def _same_cdr(theirs: bytes, ours: bytes) -> bool:
    """Equal bytes but for a few padding bytes (at most 3 per alignment, 8 in all), zero in ours."""
    differ = [i for i in range(min(len(theirs), len(ours))) if theirs[i] != ours[i]]
    return len(theirs) == len(ours) and len(differ) <= 8 and all(ours[i] == 0 for i in differ)


@pytest.fixture(scope="module")
def grey():
    return np.random.default_rng(5).integers(0, 256, (6, 10), dtype=np.uint8)


def _ros_image(grey, encoding: str, rows: np.ndarray) -> RosImage:
    msg = RosImage()
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 12, 345, "camera"
    msg.height, msg.width, msg.encoding, msg.is_bigendian = grey.shape[0], grey.shape[1], encoding, 0
    msg.step, msg.data = rows.shape[1], rows.tobytes()
    return msg


@pytest.mark.parametrize("fmt", ["mono8", "rgb8", "bgra8", "yuv422_yuy2"])
def test_ros_2_serializes_our_images_to_the_same_bytes_and_reads_ours(grey, fmt):
    msgtype, ours = encode_ros_image(grey, 12_000_000_345, fmt)
    back = rclpy_serialization.deserialize_message(ours, RosImage)
    assert (back.width, back.height, back.encoding, back.header.frame_id) == (10, 6, fmt, "camera")
    rows = np.frombuffer(bytes(back.data), np.uint8).reshape(6, back.step)
    assert _same_cdr(rclpy_serialization.serialize_message(_ros_image(grey, fmt, rows)), ours)
    assert np.array_equal(decode_ros_image(rclpy_serialization.serialize_message(back), msgtype).image, grey)


def test_ros_2_reads_our_compressed_images_and_we_read_its(grey):
    msgtype, ours = encode_ros_image(grey, 7, "png")
    back = rclpy_serialization.deserialize_message(ours, RosCompressedImage)
    assert back.format == "png"
    theirs = RosCompressedImage()
    theirs.format, theirs.data = back.format, bytes(back.data)
    theirs.header.stamp.nanosec, theirs.header.frame_id = 7, "camera"
    assert _same_cdr(rclpy_serialization.serialize_message(theirs), ours)
    assert np.array_equal(decode_ros_image(rclpy_serialization.serialize_message(theirs), msgtype).image, grey)


def test_ros_2_reads_our_camera_info_and_we_read_its():
    info = CameraInfo(640, 480, 500.5, 501.0, 320.2, 239.7, "plumb_bob", (-0.2, 0.05, 0.001, -0.002, 0.0))
    back = rclpy_serialization.deserialize_message(camera_info_to_ros(info, 9), RosCameraInfo)
    assert list(back.k) == [500.5, 0.0, 320.2, 0.0, 501.0, 239.7, 0.0, 0.0, 1.0]
    assert list(back.d) == list(info.d) and back.distortion_model == "plumb_bob"
    theirs = RosCameraInfo()
    theirs.width, theirs.height, theirs.distortion_model = 1280, 720, "rational_polynomial"
    theirs.k = [900.0, 0.0, 640.0, 0.0, 905.0, 360.0, 0.0, 0.0, 1.0]
    theirs.d = [0.1, -0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0]
    assert camera_info_from_ros(rclpy_serialization.serialize_message(theirs)) == CameraInfo(
        1280, 720, 900.0, 905.0, 640.0, 360.0, "rational_polynomial", (0.1, -0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0))


@pytest.mark.process
def test_ros_2_computes_the_type_hashes_our_keys_carry():
    types = [ros2_wire.IMAGE, ros2_wire.COMPRESSED_IMAGE, ros2_wire.CAMERA_INFO]
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_DOMAIN_ID": "101"}
    proc = subprocess.run([sys.executable, str(PEER), *types], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    hashes = json.loads(proc.stdout.strip().splitlines()[-1])
    assert hashes == {t: ros2_wire.type_hash(t) for t in types}
