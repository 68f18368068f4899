"""The ROS 2 wire format (rmw_zenoh_cpp) against its design document's rules and examples, and
the camera messages' conversions.

Expected values and where they come from:

* key expressions and liveliness tokens: the examples in rmw_zenoh's ``docs/design.md``
  ("Topic and Service name mapping to Zenoh key expressions", "Graph Cache"), copied verbatim;
* QoS field: ``qos_to_keyexpr`` in rmw_zenoh's ``liveliness_utils.cpp`` against its defaults
  (reliable, volatile, keep last, depth 42, infinite durations);
* attachment: the byte layout the design document lists under "Publishers";
* RIHS01 hashes: the values ROS 2 Jazzy prints in ``ros2 topic info -v`` and that rosidl's
  generator tests hold as golden hashes (the String one is also the design document's).
"""

import threading
import time

import cv2
import numpy as np
import pytest
import xxhash

from ibvs_common import ros2_wire
from ibvs_common.camera_stream import CameraStream
from ibvs_common.image_wire import (CameraInfo, FrameError, camera_info_from_ros, camera_info_to_ros, decode_ros_image,
                                  encode_ros_image)
from ibvs_common.ros2_node import Ros2Node
from ibvs_common.ros2_wire import (DEFAULT_QOS, QoS, Attachment, dds_type_name, endpoint_token, entity_gid, node_token,
                                 topic_key, type_hash)
from ibvs_common.zenoh_session import open_session
from tests.processes import free_tcp_port

GOLDEN_RIHS01 = {
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
}
STRING = "std_msgs/msg/String"


@pytest.mark.parametrize("msgtype", sorted(GOLDEN_RIHS01))
def test_type_hashes_are_ros_2s_rihs01(msgtype):
    assert type_hash(msgtype) == GOLDEN_RIHS01[msgtype]


def test_data_key_expressions_are_the_design_documents():
    string_hash = GOLDEN_RIHS01[STRING]
    assert topic_key(0, "chatter", STRING) == f"0/chatter/std_msgs::msg::dds_::String_/{string_hash}"
    assert topic_key(0, "/robot1/chatter", STRING) == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{string_hash}"
    assert topic_key(0, "/camera/image_raw", "sensor_msgs/msg/Image") == (
        "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/" + GOLDEN_RIHS01["sensor_msgs/msg/Image"])
    assert dds_type_name("sensor_msgs/msg/CompressedImage") == "sensor_msgs::msg::dds_::CompressedImage_"
    for bad in ("", "/", "a//b", "a/*", "a b"):
        with pytest.raises(ValueError):
            topic_key(0, bad, STRING)


def test_liveliness_tokens_are_the_design_documents():
    string_hash = GOLDEN_RIHS01[STRING]
    assert node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "", "listener") == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener")
    assert endpoint_token("MS", 2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "", "listener", "chatter", STRING,
                          DEFAULT_QOS) == (
        f"@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{string_hash}/::,10:,:,:,,")
    assert endpoint_token("MP", 2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "", "talker", "/chatter", STRING,
                          QoS(depth=7)) == (
        f"@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{string_hash}/::,7:,:,:,,")
    # a namespace and a topic in it are mangled ('/' -> '%')
    token = endpoint_token("MP", 0, "ab", 0, 3, "/drone1", "cam", "/drone1/camera/image_raw", "sensor_msgs/msg/Image",
                           QoS("best_effort", "volatile", 5))
    assert token.split("/")[6:10] == ["%", "%drone1", "cam", "%drone1%camera%image_raw"]
    assert token.endswith("/2::,5:,:,:,,")


def test_qos_field_leaves_rmw_zenohs_defaults_empty():
    assert QoS().keyexpr() == "::,:,:,:,,"
    assert QoS("best_effort", "transient_local", 1).keyexpr() == "2:1:,1:,:,:,,"


def test_attachment_layout_sequence_timestamp_gid():
    gid = bytes(range(16))
    data = Attachment(7, 1_700_000_000_123_456_789, gid).to_bytes()
    assert len(data) == 33
    assert int.from_bytes(data[0:8], "little", signed=True) == 7
    assert int.from_bytes(data[8:16], "little", signed=True) == 1_700_000_000_123_456_789
    assert data[16] == 16 and data[17:] == gid
    assert Attachment.from_bytes(data) == Attachment(7, 1_700_000_000_123_456_789, gid)
    for bad in (data[:-1], data + b"\0", data[:16] + b"\x08" + data[17:]):
        with pytest.raises(ValueError):
            Attachment.from_bytes(bad)


def test_gid_is_the_xxh3_128_of_the_token_low_half_first_little_endian():
    token = "@ros2_lv/0/ab/0/1/MP/%/%/cam/%camera%image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_x/2::,5:,:,:,,"
    h = xxhash.xxh3_128_intdigest(token.encode())
    assert entity_gid(token) == (h % 2**64).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")
    assert entity_gid(token) == xxhash.xxh3_128(token.encode()).digest()[::-1]


def test_a_node_on_a_real_session_shows_in_the_graph_and_attaches_every_sample():
    port = free_tcp_port()
    with open_session("peer", listen=[f"tcp/127.0.0.1:{port}"]) as a, \
            open_session("peer", connect=[f"tcp/127.0.0.1:{port}"]) as b:
        got, arrived = [], threading.Event()

        def on_sample(sample):
            got.append((str(sample.key_expr), sample.payload.to_bytes(), sample.attachment.to_bytes()))
            arrived.set()

        b.declare_subscriber("0/**", on_sample)
        node = Ros2Node(a, "cam", domain_id=0)
        pub = node.publisher("/camera/image_raw", ros2_wire.IMAGE)
        deadline = time.monotonic() + 10
        while not arrived.is_set() and time.monotonic() < deadline:
            pub.put(b"\x00\x01\x00\x00payload")
            arrived.wait(0.1)
        key, payload, attachment = got[0]
        assert key == topic_key(0, "/camera/image_raw", ros2_wire.IMAGE)
        parsed = Attachment.from_bytes(attachment)
        assert parsed.gid == pub.gid and parsed.seq >= 1 and abs(parsed.stamp_ns - time.time_ns()) < 10e9
        tokens = sorted(str(r.ok.key_expr) for r in b.liveliness().get("@ros2_lv/0/**", timeout=5.0) if r.ok)
        zid = str(a.info.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/cam" in tokens
        assert (f"@ros2_lv/0/{zid}/0/1/MP/%/%/cam/%camera%image_raw/sensor_msgs::msg::dds_::Image_/"
                f"{GOLDEN_RIHS01['sensor_msgs/msg/Image']}/2::,5:,:,:,,") in tokens
        assert pub.gid == entity_gid(next(t for t in tokens if "/MP/" in t))
        node.close()


def test_a_subscription_takes_a_humble_publisher_without_type_hash():
    port = free_tcp_port()
    with open_session("peer", listen=[f"tcp/127.0.0.1:{port}"]) as a, \
            open_session("peer", connect=[f"tcp/127.0.0.1:{port}"]) as b:
        arrived = threading.Event()
        node = Ros2Node(b, "companion")
        node.subscribe("/camera/image_raw", ros2_wire.IMAGE, lambda sample: arrived.set())
        humble_key = "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/TypeHashNotSupported"
        deadline = time.monotonic() + 10
        while not arrived.is_set() and time.monotonic() < deadline:
            a.put(humble_key, b"x")
            arrived.wait(0.1)
        assert arrived.is_set()


# ---- the camera messages ---------------------------------------------------------------------------------------
@pytest.fixture
def colour():
    """A BGR image whose channels differ, so a swapped channel order would show."""
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


@pytest.mark.parametrize("fmt", ["mono8", "rgb8", "bgr8", "rgba8", "bgra8", "yuv422_yuy2", "yuv422", "png"])
def test_every_pixel_format_comes_back_as_the_same_grey_image(fmt):
    grey = np.random.default_rng(2).integers(0, 256, (48, 64), dtype=np.uint8)
    msgtype, payload = encode_ros_image(grey, 1_500_000_000, fmt)
    frame = decode_ros_image(payload, msgtype)
    assert frame.stamp_ns == 1_500_000_000
    assert np.array_equal(frame.image, grey)


def test_colour_images_are_turned_grey_in_their_own_channel_order(colour):
    expected = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    T = ros2_wire.typestore().types
    for encoding, data in (("bgr8", colour), ("rgb8", colour[..., ::-1]),
                           ("bgra8", cv2.cvtColor(colour, cv2.COLOR_BGR2BGRA)), ("rgba8", cv2.cvtColor(colour, cv2.COLOR_BGR2RGBA))):
        rows = np.ascontiguousarray(data).reshape(48, -1)
        padded = np.pad(rows, ((0, 0), (0, 8)))  # a stride beyond the row, as some drivers send
        msg = T[ros2_wire.IMAGE](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                                                     frame_id="cam"),
                                 height=48, width=64, encoding=encoding, is_bigendian=0, step=padded.shape[1],
                                 data=padded.reshape(-1))
        frame = decode_ros_image(ros2_wire.serialize(msg, ros2_wire.IMAGE), ros2_wire.IMAGE)
        assert np.array_equal(frame.image, expected), encoding


def test_a_yuy2_image_gives_its_luma(colour):
    grey = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    yuyv = np.stack([grey, np.random.default_rng(3).integers(0, 256, grey.shape, dtype=np.uint8)], axis=-1)
    T = ros2_wire.typestore().types
    msg = T[ros2_wire.IMAGE](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
                             height=48, width=64, encoding="yuv422_yuy2", is_bigendian=0, step=128, data=yuyv.reshape(-1))
    assert np.array_equal(decode_ros_image(ros2_wire.serialize(msg, ros2_wire.IMAGE), ros2_wire.IMAGE).image, grey)


def test_jpeg_compressed_images_decode_close_to_the_original():
    grey = cv2.GaussianBlur(np.random.default_rng(4).integers(0, 256, (48, 64), dtype=np.uint8), (0, 0), 2)
    msgtype, payload = encode_ros_image(grey, 5, "jpeg", jpeg_quality=95)
    assert msgtype == ros2_wire.COMPRESSED_IMAGE
    assert np.abs(decode_ros_image(payload, msgtype).image.astype(int) - grey).max() <= 4


@pytest.mark.parametrize("mutate, reason", [
    (lambda T, h: T[ros2_wire.IMAGE](header=h, height=4, width=4, encoding="mono16", is_bigendian=0, step=8,
                                      data=np.zeros(32, np.uint8)), "unsupported ROS image encoding"),
    (lambda T, h: T[ros2_wire.IMAGE](header=h, height=4, width=4, encoding="rgb8", is_bigendian=0, step=4,
                                      data=np.zeros(16, np.uint8)), "do not fit"),
    (lambda T, h: T[ros2_wire.IMAGE](header=h, height=40000, width=40000, encoding="mono8", is_bigendian=0, step=40000,
                                      data=np.zeros(1, np.uint8)), "pixel budget"),
])
def test_bad_images_are_refused_with_the_reason(mutate, reason):
    T = ros2_wire.typestore().types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    with pytest.raises(FrameError, match=reason):
        decode_ros_image(ros2_wire.serialize(mutate(T, header), ros2_wire.IMAGE), ros2_wire.IMAGE)
    with pytest.raises(FrameError, match="not a CDR"):
        decode_ros_image(b"\x00\x01\x00\x00garbage", ros2_wire.IMAGE)
    msg = T[ros2_wire.COMPRESSED_IMAGE](header=header, format="jpeg", data=np.frombuffer(b"\xff\xd8garbage", np.uint8))
    with pytest.raises(FrameError, match="does not decode"):
        decode_ros_image(ros2_wire.serialize(msg, ros2_wire.COMPRESSED_IMAGE), ros2_wire.COMPRESSED_IMAGE)


def test_camera_info_round_trips_intrinsics_and_distortion():
    info = CameraInfo(640, 480, 500.5, 501.0, 320.2, 239.7, "plumb_bob", (-0.2, 0.05, 0.001, -0.002, 0.0))
    assert camera_info_from_ros(camera_info_to_ros(info, 3)) == info
    eight = CameraInfo(640, 480, 500.0, 500.0, 320.0, 240.0, "rational_polynomial", tuple(np.linspace(-0.1, 0.1, 8)))
    assert camera_info_from_ros(camera_info_to_ros(eight)) == eight
    uncalibrated = CameraInfo(640, 480, 1.0, 1.0, 0.0, 0.0)
    payload = camera_info_to_ros(uncalibrated).replace(np.float64(1.0).tobytes(), np.float64(0.0).tobytes())
    with pytest.raises(FrameError, match="fx, fy must be finite and > 0"):
        camera_info_from_ros(payload)  # an uncalibrated driver's all-zero K


def test_camera_streams_follow_image_transport_naming():
    raw = CameraStream.of_ros2_topic("/camera/image_raw")
    assert (raw.image, raw.info, raw.image_type) == ("/camera/image_raw", "/camera/camera_info", ros2_wire.IMAGE)
    compressed = CameraStream.of_ros2_topic("/drone/cam/image_raw", ros2_format="jpeg")
    assert (compressed.image, compressed.info, compressed.image_type) == (
        "/drone/cam/image_raw/compressed", "/drone/cam/camera_info", ros2_wire.COMPRESSED_IMAGE)
    with pytest.raises(ValueError, match="carries CompressedImage"):
        CameraStream.of_ros2_topic("/camera/image_raw/compressed", ros2_format="rgb8")
