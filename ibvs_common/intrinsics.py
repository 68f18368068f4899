"""A pinhole camera's intrinsics, as both the plant's camera and the companion's config carry them.

``fx_px``, ``fy_px``: focal lengths (px, > 0); ``cx_px``, ``cy_px``: the principal point (px);
``width_px`` x ``height_px``: the image size (px, at most :data:`MAX_SIDE_PX` a side). Camera axes
are OpenCV's: x right, y down, z forward along the optical axis. Pure data, checked on
construction (a bad value is a ``ValueError`` naming the key).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["CameraIntrinsics", "MAX_SIDE_PX", "DISTORTION_MODELS", "check_distortion", "undistort"]

MAX_SIDE_PX = 4096
"""The largest image side (px) a camera may declare: the frame decoder's pixel budget."""

DISTORTION_MODELS = {"plumb_bob": (0, 4, 5), "rational_polynomial": (0, 8), "equidistant": (0, 4)}
"""Lens models by their ROS ``distortion_model`` name and the coefficient counts each takes:
OpenCV's ``k1, k2, p1, p2[, k3[, k4, k5, k6]]`` and its fisheye model's ``k1, k2, k3, k4``."""


def check_distortion(model: str, coefficients: tuple[float, ...]) -> None:
    """``ValueError`` unless ``model`` is one of :data:`DISTORTION_MODELS` with a count of finite
    coefficients it takes (none: no distortion)."""
    if model not in DISTORTION_MODELS:
        raise ValueError(f"distortion_model must be one of {', '.join(DISTORTION_MODELS)}, not {model!r}")
    if len(coefficients) not in DISTORTION_MODELS[model] or not all(map(math.isfinite, coefficients)):
        counts = " or ".join(map(str, DISTORTION_MODELS[model][1:]))
        raise ValueError(f"{model} distortion takes {counts} finite coefficients, got {len(coefficients)}")


@dataclass(frozen=True)
class CameraIntrinsics:
    """The pinhole matrix entries (px) and the image size (px) of one camera."""

    fx_px: float = 133.0
    fy_px: float = 133.0
    cx_px: float = 160.0
    cy_px: float = 120.0
    width_px: int = 320
    height_px: int = 240

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) and v > 0 for v in (self.fx_px, self.fy_px)):
            raise ValueError("fx_px and fy_px must be finite and > 0")
        if not all(math.isfinite(v) for v in (self.cx_px, self.cy_px)):
            raise ValueError("cx_px and cy_px must be finite")
        if not (1 <= self.width_px <= MAX_SIDE_PX and 1 <= self.height_px <= MAX_SIDE_PX):
            raise ValueError(f"width_px and height_px must be in 1-{MAX_SIDE_PX}")

    @property
    def matrix(self) -> np.ndarray:
        """The (3, 3) camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


_UNDISTORT_UNTIL = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
"""OpenCV's plain ``undistortPoints`` stops after 5 fixed-point iterations (0.1 px off in a wide
lens's corners); iterate until the normalized point moves less than this."""


def undistort(pixels: np.ndarray, matrix: np.ndarray, distortion: tuple[float, ...], model: str = "plumb_bob") -> np.ndarray:
    """Pixels (N, 2) of a camera of ``matrix`` (3, 3) and lens ``model`` / ``distortion`` ->
    undistorted normalized points (N, 2), inverted to 1e-10 (OpenCV's own inverse)."""
    pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    d = np.asarray(distortion, dtype=np.float64)
    if model == "equidistant":
        until = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        return cv2.fisheye.undistortPoints(pts, matrix, d, criteria=until).reshape(-1, 2)
    if not any(distortion):
        return cv2.undistortPoints(pts, matrix, d).reshape(-1, 2)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
        return cv2.undistortPointsIter(pts, matrix, d, None, None, _UNDISTORT_UNTIL).reshape(-1, 2)
    return cv2.undistortPoints(pts, matrix, d, None, None, None, _UNDISTORT_UNTIL).reshape(-1, 2)  # OpenCV 5
