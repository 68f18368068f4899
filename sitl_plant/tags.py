"""Fiducial markers on the ground, drawn in perspective: printed AprilTag / ArUco squares.

Each marker is OpenCV's own image of it (``cv2.aruco.generateImageMarker``, one cell =
:data:`_PX_PER_CELL` px) with a white quiet zone of one cell, lying flat on the world plane z = 0
centred on its landmark point, its top edge towards world +y. A marker is drawn by its plane's
homography onto a ``supersample``-times finer patch, colour and coverage alike, and
area-averaged down, so edges are anti-aliased as a lens and a sensor pixel make them.
"""

from __future__ import annotations

import cv2
import numpy as np

from ibvs_common import tag_family

__all__ = ["TagPainter"]

_PX_PER_CELL = 12
_BLACK_GREY = 20
"""Printed black under the lighting that makes white paper ``white_grey`` (~8 % of it)."""


class TagPainter:
    """Markers of ``family`` with ``ids`` centred on ``centres_m`` (N, 3, world), ``size_m`` the black square's side."""

    def __init__(self, family: str, ids: tuple[int, ...], centres_m: np.ndarray, size_m: float, white_grey: int = 255,
                 supersample: int = 4):
        cells = tag_family.cells_across(family)
        self.supersample = supersample
        self.textures = []
        for marker_id in ids:
            marker = cv2.aruco.generateImageMarker(tag_family.dictionary(family), int(marker_id), cells * _PX_PER_CELL, borderBits=1)
            texture = np.pad(marker, _PX_PER_CELL, constant_values=255).astype(np.float32)
            self.textures.append(_BLACK_GREY + texture / 255.0 * (white_grey - _BLACK_GREY))
        side_px = (cells + 2) * _PX_PER_CELL
        scale = size_m / (cells * _PX_PER_CELL)  # m per texture px
        half = side_px * scale / 2
        self.world_from_texture = []
        for x, y, _ in np.asarray(centres_m, dtype=float):
            # texture pixel centres are integers: pixel (0, 0) covers the quiet zone's top-left corner
            self.world_from_texture.append(np.array([[scale, 0, x - half + scale / 2], [0, -scale, y + half - scale / 2], [0, 0, 1]]))
        self.ones = np.ones((side_px, side_px), np.float32)
        self.corners_px = np.array([[-0.5, -0.5], [side_px - 0.5, -0.5], [side_px - 0.5, side_px - 0.5], [-0.5, side_px - 0.5]])

    def paint(self, image: np.ndarray, intrinsics: np.ndarray, R: np.ndarray, t: np.ndarray) -> None:
        """Draw every marker into ``image`` (H, W float32, in place) seen by the camera of matrix
        ``intrinsics`` (3, 3) at ``p_cam = R p_world + t``; a marker with a corner nearer than 2 cm
        to the camera plane (or behind it) is not drawn."""
        ss = self.supersample
        h, w = image.shape
        image_from_plane = intrinsics @ np.column_stack([R[:, 0], R[:, 1], t])
        quad = np.column_stack([self.corners_px, np.ones(4)])
        for texture, world_from_texture in zip(self.textures, self.world_from_texture):
            on_plane = quad @ world_from_texture.T  # (X, Y, 1) on z = 0
            if np.any(on_plane[:, 0] * R[2, 0] + on_plane[:, 1] * R[2, 1] + t[2] <= 0.02):
                continue
            H = image_from_plane @ world_from_texture
            proj = quad @ H.T
            uv = proj[:, :2] / proj[:, 2:3]
            x0, y0 = max(int(np.floor(uv[:, 0].min())) - 1, 0), max(int(np.floor(uv[:, 1].min())) - 1, 0)
            x1, y1 = min(int(np.ceil(uv[:, 0].max())) + 2, w), min(int(np.ceil(uv[:, 1].max())) + 2, h)
            if x0 >= x1 or y0 >= y1:
                continue
            # fine-pixel centre of coarse pixel i is ss*i + (ss-1)/2
            fine = np.array([[ss, 0, -ss * x0 + (ss - 1) / 2], [0, ss, -ss * y0 + (ss - 1) / 2], [0, 0, 1.0]]) @ H
            size = ((x1 - x0) * ss, (y1 - y0) * ss)
            colour = cv2.warpPerspective(texture, fine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            cover = cv2.warpPerspective(self.ones, fine, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            region = image[y0:y1, x0:x1]
            region *= 1.0 - cv2.resize(cover, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
            region += cv2.resize(colour, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
