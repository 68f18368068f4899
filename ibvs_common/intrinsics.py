"""A pinhole camera's intrinsics, as both the plant's camera and the companion's config carry them.

``fx_px``, ``fy_px``: focal lengths (px, > 0); ``cx_px``, ``cy_px``: the principal point (px);
``width_px`` x ``height_px``: the image size (px, at most :data:`MAX_SIDE_PX` a side). Camera axes
are OpenCV's: x right, y down, z forward along the optical axis. Pure data, checked on
construction (a bad value is a ``ValueError`` naming the key).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraIntrinsics", "MAX_SIDE_PX"]

MAX_SIDE_PX = 4096
"""The largest image side (px) a camera may declare: the frame decoder's pixel budget."""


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
