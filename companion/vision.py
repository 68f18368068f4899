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

import numpy as np

from companion.detection import BlobDetector, BlobTracker, DetectionConfig
from companion.markers import TagTracker, marker_centres
from ibvs_common.intrinsics import undistort

__all__ = ["Intrinsics", "PointMeasurement", "Rejected", "FeatureExtractor", "TagExtractor", "extractor_for"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole matrix entries (px) and the lens distortion: ``model`` ``plumb_bob`` or
    ``rational_polynomial`` (OpenCV's k1, k2, p1, p2[, k3[, k4-k6]]) or ``equidistant`` (the fisheye
    k1-k4)."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    model: str = "plumb_bob"

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel points (N, 2) -> undistorted normalized points (N, 2)."""
        return undistort(pixels, self.matrix, self.distortion, self.model)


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


class TagExtractor:
    """Frame -> :class:`PointMeasurement` or :class:`Rejected` from fiducial markers
    (:class:`~companion.markers.TagTracker`): the undistorted centres of the markers ``ids``, in
    that order; a frame missing one is rejected, naming it."""

    def __init__(self, intrinsics: Intrinsics, family: str, ids: tuple[int, ...]):
        self.intrinsics = intrinsics
        self.tracker = TagTracker(family, ids)
        self.point_count = len(ids)

    def measure(self, image: np.ndarray, stamp_ns: int) -> PointMeasurement | Rejected:
        corners, missing = self.tracker.detect(image)
        if missing:
            why = f"; {self.tracker.last_note}" if self.tracker.last_note else ""
            return Rejected(f"missing landmark: marker {', '.join(map(str, missing))} not seen{why}", stamp_ns)
        points = marker_centres(self.intrinsics.normalize(corners.reshape(-1, 2)).reshape(-1, 4, 2))
        if not np.all(np.isfinite(points)):
            return Rejected("non-finite points", stamp_ns)
        return PointMeasurement(points, stamp_ns)


def extractor_for(intrinsics: Intrinsics, detection: DetectionConfig) -> FeatureExtractor | TagExtractor:
    """The extractor the ``[detection]`` table names: blobs (``method = "blobs"``) or markers."""
    if detection.method == "tags":
        return TagExtractor(intrinsics, detection.family, detection.ids)
    return FeatureExtractor(intrinsics, detection.detector(), detection.point_count)
