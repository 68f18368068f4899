"""Lens distortion drawn into the frames: an ideal pinhole picture remapped through the lens model.

The renderer draws the scene with an ideal pinhole camera on a *canvas* (same focal lengths,
larger where the lens gathers light from outside the pinhole view, as a barrel lens does), then
:meth:`Lens.distort` samples the canvas once per output pixel: output pixel (u, v) shows the
scene at the undistorted normalized point OpenCV's inverse of the model gives for it
(:func:`~ibvs_common.intrinsics.undistort`), the same coefficients the companion
undistorts with. The map is made once (~0.3 s for 640 x 480).
"""

from __future__ import annotations

import cv2
import numpy as np

from ibvs_common.intrinsics import CameraIntrinsics, undistort
from sitl_plant.camera import PinholeCamera

__all__ = ["Lens"]

_MAX_CANVAS_GROWTH = 1.0
"""The canvas reaches at most this many image sides past each edge (a fisheye rim sees ~90 deg off
axis: beyond this the border is repeated)."""


class Lens:
    """The distortion map of ``camera`` (``camera.distortion`` not empty); :attr:`canvas` is the
    ideal pinhole picture it samples (same focal lengths, grown where the lens sees past the view)."""

    def __init__(self, camera: PinholeCamera):
        w, h = camera.width_px, camera.height_px
        vs, us = np.mgrid[0:h, 0:w].astype(np.float64)
        pixels = np.column_stack([us.ravel(), vs.ravel()]).reshape(-1, 1, 2)
        ideal = undistort(pixels, camera.matrix, camera.distortion, camera.distortion_model)
        u = ideal[:, 0] * camera.fx_px
        v = ideal[:, 1] * camera.fy_px
        grow = _MAX_CANVAS_GROWTH
        left = float(np.clip(-u.min(), 0, grow * w)) + 2
        top = float(np.clip(-v.min(), 0, grow * h)) + 2
        right = float(np.clip(u.max(), 0, grow * w)) + 2
        bottom = float(np.clip(v.max(), 0, grow * h)) + 2
        self.canvas = CameraIntrinsics(camera.fx_px, camera.fy_px, left, top, int(np.ceil(left + right)) + 1,
                              int(np.ceil(top + bottom)) + 1)
        self.map_x = (u + left).reshape(h, w).astype(np.float32)
        self.map_y = (v + top).reshape(h, w).astype(np.float32)

    def distort(self, canvas_image: np.ndarray, margin_px: int = 0) -> np.ndarray:
        """The camera's picture (H, W, float32) from the ideal canvas picture (bilinear), drawn
        ``margin_px`` past the canvas on every side."""
        if margin_px:
            return cv2.remap(canvas_image, self.map_x + margin_px, self.map_y + margin_px, cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        return cv2.remap(canvas_image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
