"""Landmark detection: bright discs on a darker ground, found with OpenCV.

Threshold the mono8 image, label connected components
(``cv2.connectedComponentsWithStats``), and refine each component to a
sub-pixel centroid: the brightness-above-local-background weighted mean over
the component grown by ``grow_px`` pixels, the background being the median of
that window's border. Pixel centres are at integer coordinates; results are
(u, v) pixels, sorted by u for a stable order (the moments need none).

Clutter (a white line, a specular spot, an extra disc) is dropped when a frame shows more bright
blobs than landmarks: the tracker keeps the blob nearest to each of the last frame's landmarks
(within its window margin), and without a track the blobs that look like the landmark discs
(compact, of one size) if exactly that many do. One disc too many without a track is rejected, not guessed; a
frame with exactly the landmark count is never filtered.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ibvs_common import tag_family

__all__ = ["DetectionConfig", "BlobDetector", "BlobTracker", "disc_like"]


@dataclass(frozen=True)
class BlobDetector:
    """Grey threshold (0-255), component area bounds (px), growth of the centroid window (px)."""

    threshold: int = 170
    min_area_px: int = 1
    max_area_px: int = 20000
    grow_px: int = 1

    def __post_init__(self) -> None:
        if not 0 < self.threshold < 255 or self.min_area_px < 1 or self.max_area_px < self.min_area_px:
            raise ValueError("threshold in (0, 255), 1 <= min_area_px <= max_area_px")

    def detect(self, image: np.ndarray) -> np.ndarray:
        """Centroids (M, 2) in px of the bright blobs of a mono8 image (H, W)."""
        return self.detect_boxes(image)[0]

    def detect_boxes(self, image: np.ndarray, window: tuple[int, int, int, int] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Centroids (M, 2) px, their refinement boxes (M, 4: x0, y0, x1, y1 px, exclusive ends),
        their components' shapes (M, 3: area, width, height, px) and whether any box reaches the
        edge of ``window`` (x0, y0, x1, y1 px; None: the whole image) inside the image, where the
        whole-image result could differ. Inside a window the result is the whole image's for every
        blob whose box stays clear of the window's edge."""
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"expected a mono8 image (H, W) uint8, got {image.shape} {image.dtype}")
        full_h, full_w = image.shape
        wx0, wy0, wx1, wy1 = window if window is not None else (0, 0, full_w, full_h)
        image = image[wy0:wy1, wx0:wx1]
        _, mask = cv2.threshold(image, self.threshold, 255, cv2.THRESH_BINARY)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        h, w = image.shape
        g = self.grow_px
        kernel = np.ones((2 * g + 1, 2 * g + 1), np.uint8)
        out, boxes, shapes, at_edge = [], [], [], False
        for label in range(1, count):
            x, y, bw, bh, area = stats[label]
            if not self.min_area_px <= area <= self.max_area_px:
                continue
            x0, y0 = max(x - g - 1, 0), max(y - g - 1, 0)
            x1, y1 = min(x + bw + g + 1, w), min(y + bh + g + 1, h)
            at_edge |= ((x - g - 1 < 0 < wx0) or (y - g - 1 < 0 < wy0) or (x + bw + g + 1 > w and wx1 < full_w)
                        or (y + bh + g + 1 > h and wy1 < full_h))
            window = image[y0:y1, x0:x1].astype(np.float32)
            grown = cv2.dilate((labels[y0:y1, x0:x1] == label).astype(np.uint8), kernel)
            border = np.concatenate([window[0], window[-1], window[:, 0], window[:, -1]])
            weights = np.clip(window - float(np.median(border)), 0, None) * grown
            total = float(weights.sum())
            if total <= 0:
                continue
            vs, us = np.mgrid[y0:y1, x0:x1]
            out.append(((weights * us).sum() / total + wx0, (weights * vs).sum() / total + wy0))
            boxes.append((x0 + wx0, y0 + wy0, x1 + wx0, y1 + wy0))
            shapes.append((area, bw, bh))
        pts = np.array(out, dtype=float).reshape(-1, 2)
        order = np.argsort(pts[:, 0])
        return (pts[order], np.array(boxes, dtype=int).reshape(-1, 4)[order],
                np.array(shapes, dtype=float).reshape(-1, 3)[order], at_edge)


def disc_like(shapes: np.ndarray) -> np.ndarray:
    """Which components (shapes (M, 3): area, width, height, px) could be a landmark disc seen at
    any tilt: not elongated (aspect <= 2.5) and filling their box as a disc or an ellipse does
    (area / box >= 0.5; pi/4 for a disc). Lines, L-shapes and rings are not."""
    area, w, h = shapes[:, 0], shapes[:, 1], shapes[:, 2]
    return (np.maximum(w, h) <= 2.5 * np.minimum(w, h)) & (area >= 0.5 * w * h)


_SAME_SIZE = 2.0
"""Blob areas within this factor of their median are of one size (the landmarks: one disc size;
at a tilt and a spread of depths their areas differ by less)."""
_OTHER_SIZE = 3.0
"""A disc-like blob this far (factor) from the landmarks' area is told from them by its size."""


class BlobTracker:
    """:class:`BlobDetector` in a window around the landmarks of the last frame, the whole image
    when that fails (the first frame, a wrong count, a blob at the window's edge).

    The window is the last blobs' boxes grown by ``margin`` (px; at least ``min_margin_px``, or
    ``margin_share`` of the boxes' span, for the motion between frames). A window result is the
    whole-image result for the same blobs (same pixels, same refinement windows; equal to float
    rounding, ~1e-13 px), so tracking changes the cost, not the centroids; clutter outside the
    window is not seen. More blobs than landmarks: see :meth:`_pick` (``clutter_dropped`` counts
    the frames it kept ``count`` of them; ``last_note`` says how the last frame's were chosen)."""

    def __init__(self, detector: BlobDetector, count: int, min_margin_px: int = 16, margin_share: float = 0.25):
        self.detector, self.count = detector, count
        self.min_margin_px, self.margin_share = min_margin_px, margin_share
        self.window: tuple[int, int, int, int] | None = None
        self.last: np.ndarray | None = None  # the last frame's landmark centroids (count, 2) px
        self.fallbacks = 0
        self.clutter_dropped = 0
        self.last_note = ""

    def detect(self, image: np.ndarray) -> np.ndarray:
        """Centroids (M, 2) px, as :meth:`BlobDetector.detect` (``count`` of them when the frame's
        extra blobs could be told from the landmarks)."""
        self.last_note = ""
        if self.window is not None:
            pts, boxes, shapes, at_edge = self.detector.detect_boxes(image, self.window)
            if not at_edge and len(pts) >= self.count:
                picked = self._pick(pts, shapes)
                if picked is not None:
                    return self._keep(pts, boxes, picked, image.shape)
            self.fallbacks += 1
        pts, boxes, shapes, _ = self.detector.detect_boxes(image)
        picked = self._pick(pts, shapes) if len(pts) >= self.count else None
        if picked is None:
            self.window = self.last = None
            return pts
        return self._keep(pts, boxes, picked, image.shape)

    def _pick(self, pts: np.ndarray, shapes: np.ndarray) -> np.ndarray | None:
        """Indices of the ``count`` landmarks among ``pts`` (all of them if there are ``count``):
        with a track, the blob nearest to each last landmark, each within the margin and none
        taken twice; else the disc-like blobs (:func:`disc_like`) if there are exactly ``count``
        of them, or exactly ``count`` of one size (areas within 2x of their median) with every other
        one more than 3x off it (a specular spot, a plate). None: cannot tell (``last_note`` says
        why), and the frame is rejected rather than guessed."""
        if len(pts) == self.count:
            return np.arange(self.count)
        if self.last is not None:
            gate = max(self.min_margin_px, self.margin_share * float(np.ptp(self.last, axis=0).max()))
            dist = np.linalg.norm(self.last[:, None, :] - pts[None, :, :], axis=2)
            nearest = dist.argmin(axis=1)
            if len(set(nearest.tolist())) == self.count and dist[np.arange(self.count), nearest].max() <= gate:
                self.last_note = f"kept the {self.count} blobs nearest the tracked landmarks, dropped {len(pts) - self.count}"
                return np.sort(nearest)
        discs = np.flatnonzero(disc_like(shapes))
        if len(discs) > self.count:  # the landmarks are one size: a spot or a plate is not
            ratio = np.abs(np.log(shapes[discs, 0] / np.median(shapes[discs, 0])))
            same, other = discs[ratio <= np.log(_SAME_SIZE)], discs[ratio > np.log(_SAME_SIZE)]
            if len(same) == self.count and np.all(np.abs(np.log(shapes[other, 0] / np.median(shapes[same, 0]))) > np.log(_OTHER_SIZE)):
                discs = same
        if len(discs) != self.count:  # more discs of the landmarks' size than landmarks: a guess
            self.last_note = (f"{len(discs)} of them disc-like of one size and no track to tell the landmarks by"
                              if self.last is None else f"{len(discs)} of them disc-like and none within the track's gate")
            return None
        self.last_note = f"kept the {self.count} disc-like blobs of one size, dropped {len(pts) - self.count} others"
        return discs

    def _keep(self, pts: np.ndarray, boxes: np.ndarray, picked: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        if len(pts) > self.count:
            self.clutter_dropped += 1
        self.last = pts[picked]
        self.window = self._window_around(boxes[picked], shape)
        return self.last

    def _window_around(self, boxes: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, int, int]:
        x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
        x1, y1 = boxes[:, 2].max(), boxes[:, 3].max()
        margin = max(self.min_margin_px, int(self.margin_share * max(x1 - x0, y1 - y0)))
        h, w = shape
        return max(int(x0) - margin, 0), max(int(y0) - margin, 0), min(int(x1) + margin, w), min(int(y1) + margin, h)


@dataclass(frozen=True)
class DetectionConfig(BlobDetector):
    """The ``[detection]`` table: ``method = "blobs"`` (bright discs: the detector's settings and
    the landmark count a frame must show) or ``"tags"`` (fiducial markers of ``family``, e.g.
    ``apriltag_36h11``, with ``tag_ids``, default 0 to ``point_count`` - 1:
    :mod:`companion.markers`)."""

    point_count: int = 4
    method: str = "blobs"
    family: str = "apriltag_36h11"
    tag_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.method not in ("blobs", "tags"):
            raise ValueError(f"method must be blobs or tags, not {self.method!r}")
        if self.point_count < 3:
            raise ValueError("point_count must be >= 3")
        if self.method == "tags":
            tag_family.check_ids(self.family, self.ids)
            if len(self.ids) != self.point_count:
                raise ValueError(f"tag_ids names {len(self.ids)} markers, point_count is {self.point_count}")

    @property
    def ids(self) -> tuple[int, ...]:
        """The landmarks' marker ids (``method = "tags"``), in order."""
        return tuple(self.tag_ids) or tuple(range(self.point_count))

    def detector(self) -> BlobDetector:
        return BlobDetector(self.threshold, self.min_area_px, self.max_area_px, self.grow_px)
