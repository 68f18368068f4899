"""Landmark detection: bright discs on a darker ground, found with OpenCV.

Threshold the mono8 image, label connected components
(``cv2.connectedComponentsWithStats``), and refine each component to a
sub-pixel centroid: the brightness-above-local-background weighted mean over
the component grown by ``grow_px`` pixels, the background being the median of
that window's border. Pixel centres are at integer coordinates; results are
(u, v) pixels, sorted by u for a stable order (the moments need none).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["DetectionConfig", "BlobDetector"]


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
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"expected a mono8 image (H, W) uint8, got {image.shape} {image.dtype}")
        _, mask = cv2.threshold(image, self.threshold, 255, cv2.THRESH_BINARY)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        h, w = image.shape
        g = self.grow_px
        kernel = np.ones((2 * g + 1, 2 * g + 1), np.uint8)
        out = []
        for label in range(1, count):
            x, y, bw, bh, area = stats[label]
            if not self.min_area_px <= area <= self.max_area_px:
                continue
            x0, y0 = max(x - g - 1, 0), max(y - g - 1, 0)
            x1, y1 = min(x + bw + g + 1, w), min(y + bh + g + 1, h)
            window = image[y0:y1, x0:x1].astype(np.float32)
            grown = cv2.dilate((labels[y0:y1, x0:x1] == label).astype(np.uint8), kernel)
            border = np.concatenate([window[0], window[-1], window[:, 0], window[:, -1]])
            weights = np.clip(window - float(np.median(border)), 0, None) * grown
            total = float(weights.sum())
            if total <= 0:
                continue
            vs, us = np.mgrid[y0:y1, x0:x1]
            out.append(((weights * us).sum() / total, (weights * vs).sum() / total))
        pts = np.array(out, dtype=float).reshape(-1, 2)
        return pts[np.argsort(pts[:, 0])]


@dataclass(frozen=True)
class DetectionConfig(BlobDetector):
    """The ``[detection]`` table: the detector's settings and the landmark count a frame must show."""

    point_count: int = 4

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.point_count < 3:
            raise ValueError("point_count must be >= 3")

    def detector(self) -> BlobDetector:
        return BlobDetector(self.threshold, self.min_area_px, self.max_area_px, self.grow_px)
