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

``ros2``: ROS 2 messages as rmw_zenoh carries them (:mod:`ibvs_common.ros2_wire` has the keys
and the attachment): a ``sensor_msgs/msg/Image`` in CDR, its ``encoding`` one of
:data:`ROS_PIXEL_FORMATS` (what usb_cam, v4l2_camera and camera_ros publish), or a
``sensor_msgs/msg/CompressedImage`` (JPEG or PNG). Either is turned into mono8 with OpenCV;
``header.stamp`` is the exposure time. A ROS image has no sequence number: frames are matched
by stamp. Intrinsics come as a ``sensor_msgs/msg/CameraInfo`` (:func:`camera_info_to_ros`).

Camera info on the ``raw``/``jpeg`` keys (``<ns>/camera/info``) is JSON: ``{"width", "height",
"fx", "fy", "cx", "cy", "distortion_model", "d"}`` (px; ``plumb_bob`` with k1, k2, p1, p2, k3, or
``rational_polynomial`` with 8 coefficients, ``equidistant``: the fisheye k1-k4).
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import asdict, dataclass, field

MAX_FRAME_PIXELS = 4096 * 4096
"""The pixel budget of a frame: a larger one (announced or inside a JPEG) is refused before it is
decoded, so a 367-byte JPEG declaring 30000 x 30000 px cannot take gigabytes."""
# OpenCV's own guard (OPENCV_IO_MAX_IMAGE_PIXELS, read by its decoders before they allocate) is set
# to this budget in ibvs_common/__init__.py, which runs before any module of the project imports cv2

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ibvs_common import ros2_wire  # noqa: E402

__all__ = ["Frame", "FrameError", "CameraInfo", "ENCODINGS", "ROS_PIXEL_FORMATS", "ROS_COMPRESSED_FORMATS", "MAX_FRAME_PIXELS",
           "encode_frame", "decode_frame", "encode_ros_image", "decode_ros_image", "camera_info_to_ros", "camera_info_from_ros"]

ENCODINGS = ("raw", "jpeg", "ros2")
ROS_PIXEL_FORMATS = ("mono8", "rgb8", "bgr8", "rgba8", "bgra8", "yuv422_yuy2", "yuv422")
"""``sensor_msgs/msg/Image`` encodings read (``yuv422`` is ROS's UYVY) and written."""
ROS_COMPRESSED_FORMATS = ("jpeg", "png")
_TO_GREY = {"rgb8": (3, cv2.COLOR_RGB2GRAY), "bgr8": (3, cv2.COLOR_BGR2GRAY), "rgba8": (4, cv2.COLOR_RGBA2GRAY),
            "bgra8": (4, cv2.COLOR_BGRA2GRAY), "yuv422_yuy2": (2, cv2.COLOR_YUV2GRAY_YUY2), "yuv422": (2, cv2.COLOR_YUV2GRAY_UYVY)}
_DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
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
    """Pinhole intrinsics (px) and the lens distortion of a camera (model and coefficients)."""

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
        most = _DISTORTION_MODELS.get(self.distortion_model)
        if most is None or len(self.d) > most or not all(map(number, self.d)):
            raise FrameError("camera info: distortion must be plumb_bob (at most 5 finite coefficients), "
                             "rational_polynomial (at most 8) or equidistant (at most 4)")

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def from_json(cls, payload: bytes) -> "CameraInfo":
        try:
            data = json.loads(payload)
            return cls(**{**data, "d": tuple(data.get("d", ()))})
        except (ValueError, TypeError) as exc:
            raise FrameError(f"camera info is not valid JSON of the documented fields: {exc}") from exc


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
        return encode_ros_image(img, frame.stamp_ns, "mono8")[1]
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
        return decode_ros_image(payload, ros2_wire.IMAGE)
    raise FrameError(f"unknown frame encoding {encoding!r}; use one of {ENCODINGS}")


def _header(stamp_ns: int, frame_id: str):
    T = ros2_wire.typestore().types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)


def _from_grey(img: np.ndarray, pixel_format: str) -> np.ndarray:
    """A mono8 image (H, W) in ``pixel_format``, as (H, W * bytes per pixel) rows."""
    if pixel_format == "mono8":
        return img
    if pixel_format in ("yuv422_yuy2", "yuv422"):  # Y0 U Y1 V (YUY2) or U Y0 V Y1 (UYVY), chroma neutral
        pairs = np.stack([img, np.full_like(img, 128)], axis=-1)
        return (pairs if pixel_format == "yuv422_yuy2" else pairs[..., ::-1]).reshape(img.shape[0], -1)
    code = {"rgb8": cv2.COLOR_GRAY2RGB, "bgr8": cv2.COLOR_GRAY2BGR, "rgba8": cv2.COLOR_GRAY2RGBA, "bgra8": cv2.COLOR_GRAY2BGRA}
    if pixel_format not in code:
        raise FrameError(f"unknown ROS pixel format {pixel_format!r}; use one of {ROS_PIXEL_FORMATS}")
    return cv2.cvtColor(img, code[pixel_format]).reshape(img.shape[0], -1)


def encode_ros_image(image: np.ndarray, stamp_ns: int, pixel_format: str = "mono8", frame_id: str = "camera",
                     jpeg_quality: int = 95) -> tuple[str, bytes]:
    """(message type, CDR payload) of a mono8 (H, W) or BGR (H, W, 3) image: a
    ``sensor_msgs/msg/Image`` in ``pixel_format`` (:data:`ROS_PIXEL_FORMATS`), or for ``jpeg`` /
    ``png`` a ``sensor_msgs/msg/CompressedImage``."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        if pixel_format == "bgr8":
            rows = img.reshape(img.shape[0], -1)
        elif pixel_format in ROS_COMPRESSED_FORMATS:
            rows = img
        else:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif img.ndim != 2:
        raise FrameError(f"images are mono8 (H, W) or BGR (H, W, 3), got shape {img.shape}")
    T = ros2_wire.typestore().types
    header = _header(stamp_ns, frame_id)
    if pixel_format in ROS_COMPRESSED_FORMATS:
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if pixel_format == "jpeg" else []
        ok, buf = cv2.imencode("." + ("jpg" if pixel_format == "jpeg" else "png"), img, params)
        if not ok:
            raise FrameError(f"{pixel_format} encoding failed")
        msg = T[ros2_wire.COMPRESSED_IMAGE](header=header, format=pixel_format, data=buf.reshape(-1))
        return ros2_wire.COMPRESSED_IMAGE, ros2_wire.serialize(msg, ros2_wire.COMPRESSED_IMAGE)
    if img.ndim == 2:
        rows = _from_grey(img, pixel_format)
    h = rows.shape[0]
    w = img.shape[1]
    msg = T[ros2_wire.IMAGE](header=header, height=h, width=w, encoding=pixel_format, is_bigendian=0,
                             step=rows.shape[1], data=np.ascontiguousarray(rows).reshape(-1))
    return ros2_wire.IMAGE, ros2_wire.serialize(msg, ros2_wire.IMAGE)


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


MAX_ROS_PAYLOAD_BYTES = 4 * MAX_FRAME_PIXELS + 65536
"""The largest CDR image payload deserialized: the pixel budget at 4 bytes a pixel, plus headers."""


def _ros_image_size(payload: bytes) -> tuple[int, int] | None:
    """(width, height) read from a CDR ``sensor_msgs/msg/Image`` without deserializing it (the
    encapsulation header, the stamp, the frame id string, then height and width), or None if the
    payload is too short to hold them."""
    if len(payload) < 16:
        return None
    little = payload[1] == 1  # CDR_LE
    u32 = struct.Struct("<I" if little else ">I")
    (id_len,) = u32.unpack_from(payload, 12)  # after the 4-byte encapsulation and the 8-byte stamp
    offset = 16 + id_len
    offset += -(offset - 4) % 4  # CDR aligns from the end of the encapsulation header
    if offset + 8 > len(payload):
        return None
    (height,) = u32.unpack_from(payload, offset)
    (width,) = u32.unpack_from(payload, offset + 4)
    return width, height


def decode_ros_image(payload: bytes, msgtype: str) -> Frame:
    """A mono8 :class:`Frame` of a CDR ``sensor_msgs/msg/Image`` or ``CompressedImage``; raises
    :class:`FrameError` with the reason (malformed CDR, unknown encoding, size or stride wrong,
    beyond the pixel budget, undecodable compressed data)."""
    if len(payload) > MAX_ROS_PAYLOAD_BYTES:
        raise FrameError(f"ROS {msgtype.rsplit('/', 1)[-1]} of {len(payload)} bytes is over the budget "
                         f"({MAX_ROS_PAYLOAD_BYTES} bytes): not deserialized")
    size = _ros_image_size(payload) if msgtype == ros2_wire.IMAGE else None
    if size is not None and not 0 < size[0] * size[1] <= MAX_FRAME_PIXELS:
        raise FrameError(f"ROS image of {size[0]}x{size[1]} px is outside the pixel budget: not deserialized")
    try:
        msg = ros2_wire.deserialize(bytes(payload), msgtype)
    except Exception as exc:  # rosbags raises several types for malformed CDR
        raise FrameError(f"not a CDR {msgtype}: {exc}") from exc
    if msgtype == ros2_wire.COMPRESSED_IMAGE:
        data = np.asarray(msg.data, dtype=np.uint8)
        if not len(data):
            raise FrameError("CompressedImage with no data")
        try:
            img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        except cv2.error as exc:
            raise FrameError(f"CompressedImage ({msg.format}) does not decode: {str(exc).strip().splitlines()[-1][:120]}") from None
        if img is None:
            raise FrameError(f"CompressedImage ({msg.format[:40]}) does not decode (or exceeds the pixel budget)")
        return Frame(img, _stamp_ns(msg.header), -1)
    w, h, step = int(msg.width), int(msg.height), int(msg.step)
    if not 0 < w * h <= MAX_FRAME_PIXELS:
        raise FrameError(f"ROS image of {w}x{h} px is outside the pixel budget")
    channels, code = (1, None) if msg.encoding == "mono8" else _TO_GREY.get(msg.encoding, (0, None))
    if not channels:
        raise FrameError(f"unsupported ROS image encoding {msg.encoding[:40]!r}; supported: {ROS_PIXEL_FORMATS}")
    if step < w * channels or len(msg.data) != step * h:
        raise FrameError(f"ROS image {w}x{h} {msg.encoding}: step {step} and {len(msg.data)} data bytes do not fit")
    rows = np.asarray(msg.data, dtype=np.uint8).reshape(h, step)[:, : w * channels]
    img = rows if code is None else cv2.cvtColor(np.ascontiguousarray(rows).reshape(h, w, channels), code)
    return Frame(img, _stamp_ns(msg.header), -1)


def camera_info_to_ros(info: CameraInfo, stamp_ns: int = 0, frame_id: str = "camera") -> bytes:
    """``info`` as a CDR ``sensor_msgs/msg/CameraInfo`` (K, D; R identity, P = [K | 0])."""
    T = ros2_wire.typestore().types
    k = np.array([info.fx, 0.0, info.cx, 0.0, info.fy, info.cy, 0.0, 0.0, 1.0])
    p = np.array([info.fx, 0.0, info.cx, 0.0, 0.0, info.fy, info.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    msg = T[ros2_wire.CAMERA_INFO](header=_header(stamp_ns, frame_id), height=info.height, width=info.width,
                                  distortion_model=info.distortion_model, d=np.asarray(info.d, dtype=float),
                                  k=k, r=np.eye(3).reshape(-1), p=p, binning_x=0, binning_y=0, roi=roi)
    return ros2_wire.serialize(msg, ros2_wire.CAMERA_INFO)


def camera_info_from_ros(payload: bytes) -> CameraInfo:
    """The intrinsics of a CDR ``sensor_msgs/msg/CameraInfo`` (fx, fy, cx, cy from K; D);
    :class:`FrameError` if malformed or outside what :class:`CameraInfo` accepts."""
    try:
        msg = ros2_wire.deserialize(bytes(payload), ros2_wire.CAMERA_INFO)
        k = [float(v) for v in msg.k]
        return CameraInfo(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5],
                          msg.distortion_model or "plumb_bob", tuple(float(v) for v in msg.d))
    except FrameError:
        raise
    except Exception as exc:
        raise FrameError(f"not a CDR sensor_msgs/msg/CameraInfo: {exc}") from exc
