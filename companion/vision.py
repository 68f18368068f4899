"""From a camera frame to the landmark points the controller uses: detect, count, undistort.

Pure apart from OpenCV calls on arrays. A frame is *rejected* (with a reason)
when it shows fewer landmarks than configured, more that clutter rejection
(:mod:`companion.detection`) cannot tell apart, or non-finite points; nothing
from it reaches the controller. The moments, features and
Jacobian of the points are computed once per frame by the control step
(:mod:`companion.control_step`), of the real or of the gravity-aligned camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from companion.detection import BlobDetector, BlobTracker

__all__ = ["Intrinsics", "PointMeasurement", "Rejected", "FeatureExtractor"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole matrix entries (px) and plumb-bob distortion (k1, k2, p1, p2, k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel points (N, 2) -> undistorted normalized points (N, 2)."""
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.matrix, np.asarray(self.distortion, dtype=np.float64)).reshape(-1, 2)


@dataclass(frozen=True)
class PointMeasurement:
    """Undistorted normalized landmark points (N, 2) of one frame and its exposure stamp (ns)."""

    points: np.ndarray
    stamp_ns: int


@dataclass(frozen=True)
class Rejected:
    """Why a frame gave no features."""

    reason: str
    stamp_ns: int


class FeatureExtractor:
    """Frame -> :class:`PointMeasurement` or :class:`Rejected`; the landmarks are tracked in a
    window around the last frame's (:class:`~companion.detection.BlobTracker`), the same
    centroids as a whole-image search at a fraction of its cost."""

    def __init__(self, intrinsics: Intrinsics, detector: BlobDetector, point_count: int):
        self.intrinsics = intrinsics
        self.detector = detector
        self.point_count = point_count
        self.tracker = BlobTracker(detector, point_count)

    def measure(self, image: np.ndarray, stamp_ns: int) -> PointMeasurement | Rejected:
        pixels = self.tracker.detect(image)
        if len(pixels) != self.point_count:
            kind = "missing" if len(pixels) < self.point_count else "extra"
            why = f" ({self.tracker.last_note})" if self.tracker.last_note else ""
            return Rejected(f"{kind} landmark: {len(pixels)} blobs, expected {self.point_count}{why}", stamp_ns)
        points = self.intrinsics.normalize(pixels)
        if not np.all(np.isfinite(points)):
            return Rejected("non-finite points", stamp_ns)
        return PointMeasurement(points, stamp_ns)
