"""Frame payloads for every encoding (ROS 2 Images of several pixel formats and compressed ones
included), and camera-info records (JSON and CDR): a frame decodes to a bounded image
or is a FrameError, and the measurement on any decoded image is points or a counted rejection."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ibvs_common.camera_stream import CameraStream
from ibvs_common.image_wire import MAX_FRAME_PIXELS, CameraInfo, FrameError, camera_info_from_ros, camera_info_to_ros
from companion.vision import FeatureExtractor, Intrinsics, PointMeasurement, Rejected
from companion.detection import BlobDetector
from tests.fuzz.conftest import fuzz

_STREAMS = {"raw": CameraStream.of_namespace("ibvs", "raw"), "jpeg": CameraStream.of_namespace("ibvs", "jpeg"),
            **{f"ros2-{fmt}": CameraStream.of_ros2_topic("/camera/image_raw", ros2_format=fmt)
               for fmt in ("mono8", "rgb8", "bgra8", "yuv422_yuy2", "jpeg", "png")}}
_VALID = {name: stream.encode(np.full((24, 32), 40, np.uint8), 123, 7) for name, stream in _STREAMS.items()}
_EXTRACTOR = FeatureExtractor(Intrinsics(200.0, 200.0, 16.0, 12.0), BlobDetector(), 4)


@st.composite
def payload(draw, encoding):
    valid = bytearray(_VALID[encoding])
    how = draw(st.sampled_from(["random", "flip", "cut", "header"]))
    if how == "random":
        return draw(st.binary(max_size=4096))
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(valid) - 1))
            valid[i] = draw(st.integers(0, 255))
        return bytes(valid)
    if how == "cut":
        return bytes(valid[: draw(st.integers(0, len(valid)))])
    start = draw(st.integers(0, min(48, len(valid) - 8)))  # hostile sizes and counts where headers sit
    valid[start:start + 8] = draw(st.sampled_from([b"\xff" * 8, b"\x00" * 8, (30000).to_bytes(4, "little") * 2,
                                                   draw(st.binary(min_size=8, max_size=8))]))
    return bytes(valid)


@pytest.mark.parametrize("encoding", sorted(_STREAMS))
def test_any_payload_is_a_bounded_frame_or_a_frame_error(encoding):
    @fuzz
    @given(data=payload(encoding))
    def check(data):
        try:
            frame = _STREAMS[encoding].decode(data)
        except FrameError as exc:
            assert str(exc)
            return
        assert frame.image.dtype == np.uint8 and frame.image.ndim == 2 and frame.image.size <= MAX_FRAME_PIXELS
        result = _EXTRACTOR.measure(frame.image, frame.stamp_ns)
        assert isinstance(result, (PointMeasurement, Rejected))

    check()


@fuzz
@given(record=st.dictionaries(st.sampled_from(["width", "height", "fx", "fy", "cx", "cy", "distortion_model", "d", "x"]),
                              st.one_of(st.integers(-10, 10**9), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                                        st.lists(st.floats(allow_nan=True), max_size=6), st.none())))
def test_any_camera_info_is_a_valid_record_or_a_frame_error(record):
    try:
        info = CameraInfo.from_json(json.dumps(record).encode())
    except FrameError:
        return
    assert info.width > 0 and info.height > 0 and np.isfinite([info.fx, info.fy, info.cx, info.cy]).all()


_VALID_INFO = camera_info_to_ros(CameraInfo(320, 240, 133.0, 133.0, 160.0, 120.0, "plumb_bob", (-0.2, 0.05, 0.0, 0.0, 0.0)))


@fuzz
@given(data=st.one_of(st.binary(max_size=1024), st.builds(
    lambda i, b, n: _VALID_INFO[:i] + bytes([b]) * n + _VALID_INFO[i + n:],
    st.integers(0, len(_VALID_INFO) - 1), st.integers(0, 255), st.integers(1, 8))))
def test_any_cdr_camera_info_is_a_valid_record_or_a_frame_error(data):
    try:
        info = camera_info_from_ros(data)
    except FrameError as exc:
        assert str(exc)
        return
    assert info.width > 0 and info.height > 0 and np.isfinite([info.fx, info.fy, info.cx, info.cy, *info.d]).all()
