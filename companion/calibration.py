"""Camera calibration files: OpenCV's (``cv2.FileStorage`` YAML/XML, as ``calibrateCamera``
samples write them) and ROS's (``camera_calibration`` / ``camera_info_manager`` YAML).

Both name the same things: ``image_width``, ``image_height``, ``camera_matrix`` (3x3, px) and
``distortion_coefficients`` (k1, k2, p1, p2[, k3[, k4, k5, k6]]); ROS adds ``distortion_model``.
OpenCV stores a matrix as ``!!opencv-matrix`` (rows, cols, dt, data), ROS as a map of rows, cols
and data; :func:`load_calibration` reads either with OpenCV's own parser.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ibvs_common.image_wire import CameraInfo, FrameError

__all__ = ["CalibrationError", "load_calibration"]


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or incomplete; the message says which."""


def _matrix(fs: cv2.FileStorage, name: str, path) -> np.ndarray:
    node = fs.getNode(name)
    if node.empty():
        raise CalibrationError(f"{path}: no {name}")
    if node.isMap() and not node.getNode("data").empty() and node.getNode("dt").empty():  # ROS: rows, cols, data
        data = node.getNode("data")
        return np.array([data.at(i).real() for i in range(data.size())], dtype=float)
    mat = node.mat()
    if mat is None:
        raise CalibrationError(f"{path}: {name} is not a matrix")
    return np.asarray(mat, dtype=float).reshape(-1)


def load_calibration(path: str | Path) -> CameraInfo:
    """The intrinsics and distortion of a calibration file; :class:`CalibrationError` if it lacks them."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"calibration file {path} does not exist")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's parser raises either for bytes it cannot read
        raise CalibrationError(f"{path}: not an OpenCV or ROS calibration file: {str(exc).strip()[:200]}") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{path}: cannot be read")
        k = _matrix(fs, "camera_matrix", path)
        if k.size != 9:
            raise CalibrationError(f"{path}: camera_matrix has {k.size} entries, not 9")
        d = _matrix(fs, "distortion_coefficients", path) if not fs.getNode("distortion_coefficients").empty() else np.zeros(5)
        width, height = (int(fs.getNode(n).real()) for n in ("image_width", "image_height"))
        model = fs.getNode("distortion_model").string() or ("rational_polynomial" if d.size == 8 else "plumb_bob")
    finally:
        fs.release()
    try:
        return CameraInfo(width, height, float(k[0]), float(k[4]), float(k[2]), float(k[5]), model, tuple(map(float, d)))
    except FrameError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
