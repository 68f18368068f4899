"""Frame payload encodings round-trip, and malformed payloads give a FrameError with the reason."""

import numpy as np
import pytest

from companion.image_wire import CameraInfo, Frame, FrameError, decode_frame, encode_frame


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
