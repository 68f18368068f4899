"""From a camera frame to the features the controller uses: detect, undistort, moments, Jacobian.

Pure apart from OpenCV calls on arrays. A frame is *rejected* (with a reason)
when it shows a landmark count other than the configured one, or a
degenerate point set; nothing from it reaches the controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from companion.detection import BlobDetector
from companion.jacobian import body_jacobian
from companion.moments import DegeneratePointSet, Moments, features_from_moments, interaction_from_moments

__all__ = ["Intrinsics", "FeatureMeasurement", "Rejected", "FeatureExtractor"]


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
class FeatureMeasurement:
    """Features (4,), body Jacobian (4, 6), the normalized points (N, 2) and the frame's stamp (ns)."""

    s: np.ndarray
    jacobian: np.ndarray
    points: np.ndarray
    stamp_ns: int


@dataclass(frozen=True)
class Rejected:
    """Why a frame gave no features."""

    reason: str
    stamp_ns: int


class FeatureExtractor:
    """Frame -> :class:`FeatureMeasurement` or :class:`Rejected`."""

    def __init__(self, intrinsics: Intrinsics, detector: BlobDetector, point_count: int, z_star_m: float,
                 a_star: float, camera_offset_flu_m: np.ndarray = np.zeros(3)):
        self.intrinsics = intrinsics
        self.detector = detector
        self.point_count = point_count
        self.z_star_m, self.a_star = z_star_m, a_star
        self.offset = np.asarray(camera_offset_flu_m, dtype=float)

    def measure(self, image: np.ndarray, stamp_ns: int) -> FeatureMeasurement | Rejected:
        pixels = self.detector.detect(image)
        if len(pixels) != self.point_count:
            kind = "missing" if len(pixels) < self.point_count else "extra"
            return Rejected(f"{kind} landmark: {len(pixels)} blobs, expected {self.point_count}", stamp_ns)
        points = self.intrinsics.normalize(pixels)
        try:
            m = Moments.from_points(points)
        except DegeneratePointSet as exc:
            return Rejected(str(exc), stamp_ns)
        s = features_from_moments(m, self.z_star_m, self.a_star)
        P = body_jacobian(interaction_from_moments(m, self.z_star_m, self.a_star), self.offset)
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(P))):
            return Rejected("non-finite features", stamp_ns)
        return FeatureMeasurement(s, P, points, stamp_ns)
