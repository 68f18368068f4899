"""Fiducial landmarks: AprilTag / ArUco markers found with OpenCV's ``cv2.aruco``, by identity.

Each configured marker id is one landmark; its point is the marker's centre, the intersection of
its diagonals, which a perspective view maps to the image of the centre exactly (a homography
keeps lines and incidence), so no pose is needed. The corners come from OpenCV's detector, refined
by lines fitted to the sides' contours (``CORNER_REFINE_CONTOUR``), in distorted pixels; :func:`marker_centres`
intersects the diagonals after undistortion. Ids that are not configured, and configured ids
seen twice in one frame, are ignored: clutter cannot change the point set, only hide a marker.

:class:`TagTracker` looks in a window around the last frame's markers first (grown by a margin
for the motion between frames) and over the whole image when a marker is missing there.
"""

from __future__ import annotations

import cv2
import numpy as np

from ibvs_common import tag_family

__all__ = ["TagTracker", "marker_centres"]

_THRESHOLD_WINDOW_PX = 7


def marker_centres(corners: np.ndarray) -> np.ndarray:
    """Centres (N, 2) of quadrilaterals ``corners`` (N, 4, 2; corners in order round each): the
    intersections of the diagonals 0-2 and 1-3."""
    p0, p1, p2, p3 = (corners[:, i, :] for i in range(4))
    d02, d13 = p2 - p0, p3 - p1
    cross = d02[:, 0] * d13[:, 1] - d02[:, 1] * d13[:, 0]
    s = ((p1 - p0)[:, 0] * d13[:, 1] - (p1 - p0)[:, 1] * d13[:, 0]) / cross
    return p0 + s[:, None] * d02


class TagTracker:
    """Markers of ``family`` with ``ids`` (the landmarks, in order) in mono8 frames."""

    def __init__(self, family: str, ids: tuple[int, ...], min_margin_px: int = 24, margin_share: float = 0.5):
        tag_family.check_ids(family, ids)
        params = cv2.aruco.DetectorParameters()
        # corners where lines fitted to each side's contour meet, and one adaptive-threshold pass
        # with a 7 px window where OpenCV's default makes three (3, 13 and 23 px): on case1-tags'
        # descent (21-64 px markers through its lens, blur, noise and JPEG) every marker is found
        # and the centres are 0.12 px off median, 0.36 px at worst, in 0.7 ms a whole 640x480 frame;
        # the default's sub-pixel corners were 0.18 / 0.67 px off in 5.4 ms
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
        params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = _THRESHOLD_WINDOW_PX
        self.detector = cv2.aruco.ArucoDetector(tag_family.dictionary(family), params)
        self.ids = tuple(int(i) for i in ids)
        self.min_margin_px, self.margin_share = min_margin_px, margin_share
        self.window: tuple[int, int, int, int] | None = None
        self.fallbacks = 0
        self.ignored = 0  # markers seen that are not landmarks (unknown ids, or a landmark's id twice)
        self.last_note = ""

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """The corners (M, 4, 2 px) of the landmarks found, in :attr:`ids` order, and the ids missing."""
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"expected a mono8 image (H, W) uint8, got {image.shape} {image.dtype}")
        self.last_note = ""
        if self.window is not None:
            x0, y0, x1, y1 = self.window
            found = self._find(image[y0:y1, x0:x1], (x0, y0))
            if len(found) == len(self.ids):
                return self._keep(found, image.shape)
            self.fallbacks += 1
        found = self._find(image, (0, 0))
        missing = [i for i in self.ids if i not in found]
        if missing:
            self.window = None
            return np.array([found[i] for i in self.ids if i in found]).reshape(-1, 4, 2), missing
        return self._keep(found, image.shape)

    def _find(self, image: np.ndarray, offset: tuple[int, int]) -> dict[int, np.ndarray]:
        corners, ids, _ = self.detector.detectMarkers(image)
        if ids is None or len(ids) == 0:
            return {}
        seen = ids.ravel().tolist()
        found, notes = {}, []
        for marker_id, quad in zip(seen, corners):
            if marker_id not in self.ids:
                notes.append(f"id {marker_id} is no landmark")
            elif seen.count(marker_id) > 1:
                notes.append(f"id {marker_id} seen {seen.count(marker_id)} times")
            else:
                found[marker_id] = quad.reshape(4, 2).astype(np.float64) + offset
        self.ignored += len(seen) - len(found)
        self.last_note = "; ".join(dict.fromkeys(notes))
        return found

    def _keep(self, found: dict[int, np.ndarray], shape: tuple[int, int]) -> tuple[np.ndarray, list[int]]:
        corners = np.array([found[i] for i in self.ids])
        lo, hi = corners.reshape(-1, 2).min(axis=0), corners.reshape(-1, 2).max(axis=0)
        margin = max(self.min_margin_px, self.margin_share * float(np.max(hi - lo)) / 2)
        h, w = shape
        self.window = (max(int(lo[0] - margin), 0), max(int(lo[1] - margin), 0),
                       min(int(np.ceil(hi[0] + margin)), w), min(int(np.ceil(hi[1] + margin)), h))
        return corners, []
