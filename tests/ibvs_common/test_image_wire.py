"""Frame payload encodings round-trip, and malformed payloads give a FrameError with the reason."""

import numpy as np
import pytest

from ibvs_common.image_wire import CameraInfo, Frame, FrameError, decode_frame, encode_frame


@pytest.fixture
def frame():
    rng = np.random.default_rng(0)
    return Frame(rng.integers(0, 256, (240, 320), dtype=np.uint8), stamp_ns=1_234_567_000, seq=42)


def test_raw_round_trips_exactly(frame):
    back = decode_frame(encode_frame(frame, "raw"), "raw")
    np.testing.assert_array_equal(back.image, frame.image)
    assert (back.stamp_ns, back.seq) == (frame.stamp_ns, frame.seq)


def test_ros2_cdr_round_trips_with_stamp(frame):
    payload = encode_frame(frame, "ros2")
    back = decode_frame(payload, "ros2")
    np.testing.assert_array_equal(back.image, frame.image)
    assert back.stamp_ns == frame.stamp_ns
    from rosbags.typesys import Stores, get_typestore

    msg = get_typestore(Stores.ROS2_HUMBLE).deserialize_cdr(payload, "sensor_msgs/msg/Image")
    assert (msg.width, msg.height, msg.encoding, msg.step) == (320, 240, "mono8", 320)


def test_jpeg_is_close_and_keeps_metadata():
    img = np.full((240, 320), 80, np.uint8)
    img[100:120, 150:170] = 255
    back = decode_frame(encode_frame(Frame(img, 5, 6), "jpeg", 95), "jpeg")
    assert np.abs(back.image.astype(int) - img).max() < 40 and (back.stamp_ns, back.seq) == (5, 6)


@pytest.mark.parametrize(
    "payload, encoding, message",
    [
        (b"short", "raw", "shorter than"),
        (b"NOPE" + bytes(28), "raw", "bad frame header"),
        (encode_frame(Frame(np.zeros((4, 4), np.uint8), 0, 0), "raw")[:-3], "raw", "needs 16 bytes"),
        (b"\x00\x01\x00\x00garbage", "ros2", "not a CDR"),
        (b"", "png", "unknown frame encoding"),
    ],
)
def test_malformed_payloads_raise_frame_error(payload, encoding, message):
    with pytest.raises(FrameError, match=message):
        decode_frame(payload, encoding)


def test_camera_info_json_round_trip_and_errors():
    info = CameraInfo(320, 240, 133.0, 133.0, 160.0, 120.0)
    assert CameraInfo.from_json(info.to_json()) == info
    with pytest.raises(FrameError):
        CameraInfo.from_json(b"{not json")


def _jpeg_declaring(width: int, height: int) -> bytes:
    """A small real JPEG whose SOF0 header is patched to declare ``width`` x ``height``."""
    data = bytearray(encode_frame(Frame(np.full((8, 8), 100, np.uint8), 1, 0), "jpeg"))
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


def test_a_jpeg_declaring_a_huge_image_is_refused_before_it_is_decoded():
    # the frame header announces 8x8 (within the budget); the JPEG inside claims 30000 x 30000 px
    with pytest.raises(FrameError, match="does not decode"):
        decode_frame(_jpeg_declaring(30000, 30000), "jpeg")


def test_an_announced_size_beyond_the_pixel_budget_is_refused():
    raw = bytearray(encode_frame(Frame(np.zeros((4, 4), np.uint8), 1, 0), "raw"))
    raw[8:16] = (30000).to_bytes(4, "little") + (30000).to_bytes(4, "little")
    with pytest.raises(FrameError, match="pixel budget"):
        decode_frame(bytes(raw), "raw")


def test_the_encoding_a_frame_claims_must_be_the_streams():
    jpeg = encode_frame(Frame(np.full((8, 8), 100, np.uint8), 1, 0), "jpeg")
    with pytest.raises(FrameError, match="on a 'raw' stream"):
        decode_frame(jpeg, "raw")
    raw = encode_frame(Frame(np.zeros((8, 8), np.uint8), 1, 0), "raw")
    with pytest.raises(FrameError, match="on a 'jpeg' stream"):
        decode_frame(raw, "jpeg")


def test_an_empty_or_garbage_jpeg_body_is_a_frame_error_not_an_opencv_exception():
    header = encode_frame(Frame(np.full((8, 8), 100, np.uint8), 1, 0), "jpeg")[:32]
    with pytest.raises(FrameError, match="no JPEG data"):
        decode_frame(header, "jpeg")
    with pytest.raises(FrameError):
        decode_frame(header + b"\xff\xd8garbage", "jpeg")


def test_a_cdr_image_declaring_a_huge_size_is_refused_before_it_is_deserialized():
    import struct
    import time

    from ibvs_common.image_wire import MAX_ROS_PAYLOAD_BYTES, _ros_image_size, decode_ros_image, encode_ros_image

    msgtype, payload = encode_ros_image(np.zeros((7, 13), np.uint8), 5, "mono8", frame_id="camera")
    assert _ros_image_size(payload) == (13, 7)
    forged = bytearray(payload)
    at = 16 + len("camera") + 1
    at += -(at - 4) % 4
    struct.pack_into("<II", forged, at, 30000, 30000)  # height, width
    started = time.monotonic()
    with pytest.raises(FrameError, match="pixel budget: not deserialized"):
        decode_ros_image(bytes(forged), msgtype)
    with pytest.raises(FrameError, match="over the budget"):
        decode_ros_image(bytes(MAX_ROS_PAYLOAD_BYTES + 1), msgtype)  # 200 MB CDR once took +570 MB
    assert time.monotonic() - started < 1.0
