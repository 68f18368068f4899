"""Camera frames on Zenoh: the three payload encodings, and the camera-info record.

``raw`` (default) and ``jpeg``: a 32-byte little-endian header, then the data::

    offset size  field
    0      4     magic b"IBVF"
    4      2     version (1)
    6      2     encoding: 0 = mono8 pixels (row-major, width*height bytes), 1 = JPEG
    8      4     width (px)
    12     4     height (px)
    16     8     stamp_ns: sim time of exposure (ns since plant start)
    24     8     seq: frame sequence number (0, 1, 2, ...)

``ros2``: a ROS 2 ``sensor_msgs/msg/Image`` serialized as CDR (little endian,
what a ROS 2 camera publishes through rmw_zenoh or zenoh-bridge-ros2dds), mono8,
``header.stamp`` = the sim time, ``header.frame_id`` = ``"camera"``. It has no
sequence number: match frames by stamp.

Camera info (``<ns>/camera/info``) is JSON: ``{"width", "height", "fx", "fy",
"cx", "cy", "distortion_model": "plumb_bob", "d": [k1, k2, p1, p2, k3]}`` (px).
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import asdict, dataclass, field
from functools import lru_cache

MAX_FRAME_PIXELS = 4096 * 4096
"""The pixel budget of a frame: a larger one (announced or inside a JPEG) is refused before it is
decoded, so a 367-byte JPEG declaring 30000 x 30000 px cannot take gigabytes."""
# OpenCV's own guard, read by its decoders before they allocate (default 2^30 px); set before cv2 loads
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_FRAME_PIXELS))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["Frame", "FrameError", "CameraInfo", "ENCODINGS", "MAX_FRAME_PIXELS", "encode_frame", "decode_frame"]

ENCODINGS = ("raw", "jpeg", "ros2")
_MAGIC = b"IBVF"
_HEADER = struct.Struct("<4sHHIIqQ")
_MONO8, _JPEG = 0, 1


class FrameError(ValueError):
    """A payload is not a valid frame; the message says why."""


@dataclass(frozen=True)
class Frame:
    """A mono8 image (H, W) uint8 with its exposure sim time (ns) and sequence number."""

    image: np.ndarray
    stamp_ns: int
    seq: int


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics (px) and plumb-bob distortion of a camera."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "plumb_bob"
    d: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        def number(v) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        if not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= 65535 for v in (self.width, self.height)):
            raise FrameError(f"camera info: width and height must be whole pixels in 1-65535, got {self.width!r} x {self.height!r}")
        if not (all(map(number, (self.fx, self.fy, self.cx, self.cy))) and self.fx > 0 and self.fy > 0):
            raise FrameError("camera info: fx, fy must be finite and > 0, cx, cy finite")
        if self.distortion_model != "plumb_bob" or len(self.d) > 5 or not all(map(number, self.d)):
            raise FrameError("camera info: distortion must be plumb_bob with at most 5 finite coefficients")

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def from_json(cls, payload: bytes) -> "CameraInfo":
        try:
            data = json.loads(payload)
            return cls(**{**data, "d": tuple(data.get("d", ()))})
        except (ValueError, TypeError) as exc:
            raise FrameError(f"camera info is not valid JSON of the documented fields: {exc}") from exc


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def encode_frame(frame: Frame, encoding: str = "raw", jpeg_quality: int = 95) -> bytes:
    """Serialize ``frame`` as ``raw``, ``jpeg`` or ``ros2`` (see the module docstring)."""
    img = np.ascontiguousarray(frame.image, dtype=np.uint8)
    if img.ndim != 2:
        raise FrameError(f"frames are mono8 (H, W), got shape {img.shape}")
    h, w = img.shape
    if encoding == "raw":
        return _HEADER.pack(_MAGIC, 1, _MONO8, w, h, frame.stamp_ns, frame.seq) + img.tobytes()
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise FrameError("JPEG encoding failed")
        return _HEADER.pack(_MAGIC, 1, _JPEG, w, h, frame.stamp_ns, frame.seq) + buf.tobytes()
    if encoding == "ros2":
        ts = _typestore()
        Image, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
        sec, nsec = divmod(int(frame.stamp_ns), 1_000_000_000)
        msg = Image(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="camera"), height=h, width=w,
                    encoding="mono8", is_bigendian=0, step=w, data=img.reshape(-1))
        return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    raise FrameError(f"unknown frame encoding {encoding!r}; use one of {ENCODINGS}")


def decode_frame(payload: bytes, encoding: str = "raw") -> Frame:
    """Parse a payload of the given encoding; raises :class:`FrameError` with the reason."""
    if encoding in ("raw", "jpeg"):
        if len(payload) < _HEADER.size:
            raise FrameError(f"payload of {len(payload)} bytes is shorter than the {_HEADER.size}-byte header")
        magic, version, kind, w, h, stamp, seq = _HEADER.unpack_from(payload)
        if magic != _MAGIC or version != 1:
            raise FrameError(f"bad frame header (magic {magic!r}, version {version})")
        if kind != {"raw": _MONO8, "jpeg": _JPEG}[encoding]:
            raise FrameError(f"a frame of kind {kind} on a {encoding!r} stream (kind {_MONO8} is raw mono8, {_JPEG} JPEG)")
        if not 0 < w * h <= MAX_FRAME_PIXELS:
            raise FrameError(f"frame of {w}x{h} px is outside the pixel budget (1 to {MAX_FRAME_PIXELS})")
        body = memoryview(payload)[_HEADER.size:]
        if kind == _MONO8:
            if len(body) != w * h:
                raise FrameError(f"mono8 frame {w}x{h} needs {w * h} bytes, got {len(body)}")
            img = np.frombuffer(body, dtype=np.uint8).reshape(h, w)
        else:
            if not len(body):
                raise FrameError("JPEG frame with no JPEG data")
            try:
                img = cv2.imdecode(np.frombuffer(body, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
            except cv2.error as exc:  # OpenCV raises for data it cannot even start on
                raise FrameError(f"JPEG data does not decode: {str(exc).strip().splitlines()[-1][:120]}") from None
            if img is None or img.shape != (h, w):
                raise FrameError("JPEG data does not decode to the announced size (or exceeds the pixel budget)")
        return Frame(img, int(stamp), int(seq))
    if encoding == "ros2":
        try:
            msg = _typestore().deserialize_cdr(bytes(payload), "sensor_msgs/msg/Image")
        except Exception as exc:  # rosbags raises several types for malformed CDR
            raise FrameError(f"not a CDR sensor_msgs/msg/Image: {exc}") from exc
        if not 0 < msg.width * msg.height <= MAX_FRAME_PIXELS:
            raise FrameError(f"ROS image of {msg.width}x{msg.height} px is outside the pixel budget")
        if msg.encoding != "mono8" or msg.step < msg.width or len(msg.data) != msg.step * msg.height:
            raise FrameError(f"unsupported ROS image: encoding {msg.encoding}, {msg.width}x{msg.height}, step {msg.step}")
        img = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, : msg.width]
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return Frame(img, int(stamp), -1)
    raise FrameError(f"unknown frame encoding {encoding!r}; use one of {ENCODINGS}")
