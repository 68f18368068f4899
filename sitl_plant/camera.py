"""Pinhole camera fixed to the body, looking down, projecting ground landmarks.

Frames: landmarks in the world frame (m, z up); camera offset ``t_c`` in body
FLU (m); camera axes ``cR_r = diag(1, -1, -1)`` from body FLU (x forward,
y right, z down along the optical axis), turned by ``mount_error_deg`` (roll,
pitch, yaw about body FLU, deg) where the camera is not mounted where the
companion believes it is. Pixels: ``u = fx X/Z + cx`` (column) and
``v = fy Y/Z + cy`` (row).

The paper's "2 pixels ~ 7.5 mm at 0.5 m" fixes ``fx = fy ~ 133 px``. A lens may distort the
picture (``distortion``, OpenCV's and ROS's models: ``plumb_bob`` k1, k2, p1, p2[, k3],
``rational_polynomial`` 8 coefficients, ``equidistant`` the fisheye k1-k4); the renderer draws
it (:mod:`sitl_plant.lens`); these projections stay the ideal pinhole ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ibvs_common.frames import CAMERA_FROM_BODY, quat_from_euler, quat_to_matrix
from ibvs_common.intrinsics import CameraIntrinsics, check_distortion

__all__ = ["PinholeCamera"]


@dataclass(frozen=True)
class PinholeCamera(CameraIntrinsics):
    """Intrinsics and image size (px, :class:`~ibvs_common.intrinsics.CameraIntrinsics`), mounting
    offset (m, body FLU) and mounting error (deg, roll / pitch / yaw about body FLU; only the
    plant's camera has one)."""

    offset_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_error_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    distortion: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_distortion(self.distortion_model, self.distortion)
        if len(self.mount_error_deg) != 3 or not all(math.isfinite(v) and abs(v) <= 10 for v in self.mount_error_deg):
            raise ValueError("mount_error_deg must be 3 finite angles within +-10 deg")

    @cached_property
    def camera_from_body(self) -> np.ndarray:
        """(3, 3) rotation, body FLU -> camera axes, the mounting error included."""
        if not any(self.mount_error_deg):
            return CAMERA_FROM_BODY
        turn = quat_to_matrix(quat_from_euler(*(math.radians(v) for v in self.mount_error_deg)))
        return CAMERA_FROM_BODY @ turn.T

    def points_in_camera(self, landmarks_world_m: np.ndarray, position_m: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Landmarks (N, 3) expressed in the camera frame (m)."""
        R = quat_to_matrix(quat)
        body = (np.asarray(landmarks_world_m, dtype=float) - position_m) @ R
        return (body - np.asarray(self.offset_flu_m)) @ self.camera_from_body.T

    def normalized(self, landmarks_world_m: np.ndarray, position_m: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """Normalized image points (N, 2) ``(X/Z, Y/Z)``; NaN rows for points behind the camera."""
        cam = self.points_in_camera(landmarks_world_m, position_m, quat)
        with np.errstate(divide="ignore", invalid="ignore"):
            pts = cam[:, :2] / cam[:, 2:3]
        pts[cam[:, 2] <= 1e-6] = np.nan
        return pts

    def to_pixels(self, normalized: np.ndarray) -> np.ndarray:
        """Normalized points (N, 2) -> pixel coordinates (N, 2)."""
        return normalized * (self.fx_px, self.fy_px) + (self.cx_px, self.cy_px)

    def to_normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) -> normalized points (N, 2)."""
        return (np.asarray(pixels, dtype=float) - (self.cx_px, self.cy_px)) / (self.fx_px, self.fy_px)

    def in_view(self, pixels: np.ndarray) -> np.ndarray:
        """Boolean (N,): finite and inside the image."""
        u, v = pixels[:, 0], pixels[:, 1]
        with np.errstate(invalid="ignore"):
            return np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= self.width_px - 1) & (v >= 0) & (v <= self.height_px - 1)

    def observe(
        self,
        landmarks_world_m: np.ndarray,
        position_m: np.ndarray,
        quat: np.ndarray,
        noise_px: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Pixel positions (N, 2) of the landmarks, with Gaussian noise of ``noise_px`` s.d."""
        pixels = self.to_pixels(self.normalized(landmarks_world_m, position_m, quat))
        if noise_px > 0:
            if rng is None:
                raise ValueError("noise needs a seeded rng")
            pixels = pixels + rng.normal(0.0, noise_px, pixels.shape)
        return pixels
