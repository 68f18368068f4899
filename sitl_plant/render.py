"""OpenCV rendering of the downward camera: a textured ground plane with white landmark discs.

The ground (world plane z = 0) carries a smooth random texture (grey 40-110,
seeded) warped into the image by the plane's homography. Each landmark is a
flat disc of ``landmark_radius_m`` on the ground, drawn as its exact
perspective outline (a 48-gon) on a ``supersample``-times finer patch and
area-averaged down, so its brightness-weighted centroid is sub-pixel
accurate. Output: mono8 (H, W). Pixel centres are at integer coordinates.

Two seeded noises: ``pixel_noise`` (grey levels, on every pixel) and
``point_noise_px``: each disc of each frame drawn shifted by a Gaussian image
offset of that s.d. (px), the paper's "Gaussian noise of 2 pixels added to the
image" (Cases 6 and 7) as a detector would then measure it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ibvs_common.frames import quat_to_matrix
from sitl_plant.camera import PinholeCamera
from sitl_plant.world import Clutter

__all__ = ["RenderSettings", "Renderer"]


@dataclass(frozen=True)
class RenderSettings:
    """Landmark disc radius (m), supersampling factor, texture extent (m) / resolution (px/m) /
    seed, landmark and ground grey levels, additive pixel noise s.d. (grey levels)."""

    landmark_radius_m: float = 0.05
    supersample: int = 4
    ground_half_extent_m: float = 10.0
    texture_px_per_m: float = 100.0
    texture_seed: int = 0
    landmark_grey: int = 255
    ground_grey_min: int = 40
    ground_grey_max: int = 110
    pixel_noise: float = 0.0
    point_noise_px: float = 0.0

    def __post_init__(self) -> None:
        if not self.landmark_radius_m > 0 or self.supersample < 1 or self.pixel_noise < 0 or self.point_noise_px < 0:
            raise ValueError("landmark_radius_m > 0, supersample >= 1, pixel_noise >= 0, point_noise_px >= 0")
        if not 0 <= self.ground_grey_min < self.ground_grey_max < self.landmark_grey <= 255:
            raise ValueError("need 0 <= ground_grey_min < ground_grey_max < landmark_grey <= 255")

    @property
    def noisy(self) -> bool:
        return self.pixel_noise > 0 or self.point_noise_px > 0


class Renderer:
    """Renders frames of ``landmarks_world_m`` (N, 3) seen by ``camera``."""

    def __init__(self, camera: PinholeCamera, landmarks_world_m: np.ndarray, settings: RenderSettings = RenderSettings(),
                 clutter: Clutter = Clutter()):
        self.camera = camera
        self.landmarks = np.asarray(landmarks_world_m, dtype=float)
        self.settings = settings
        self.texture = self._make_texture()
        self._paint(clutter)
        half = settings.ground_half_extent_m
        ppm = settings.texture_px_per_m
        # world (X, Y, 1) from texture (u, v, 1): u grows with X, v grows with -Y
        self._world_from_texture = np.array([[1 / ppm, 0, -half], [0, -1 / ppm, half], [0, 0, 1.0]])
        self._intrinsics = np.array([[camera.fx_px, 0, camera.cx_px], [0, camera.fy_px, camera.cy_px], [0, 0, 1.0]])
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        self._circle = settings.landmark_radius_m * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(48)])

    def _make_texture(self) -> np.ndarray:
        s = self.settings
        size = int(round(2 * s.ground_half_extent_m * s.texture_px_per_m))
        rng = np.random.default_rng(s.texture_seed)
        noise = rng.random((size // 8 + 1, size // 8 + 1)).astype(np.float32)
        noise = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
        noise = cv2.GaussianBlur(noise, (0, 0), 6)
        noise = (noise - noise.min()) / max(float(noise.max() - noise.min()), 1e-6)
        return (s.ground_grey_min + noise * (s.ground_grey_max - s.ground_grey_min)).astype(np.uint8)

    def _paint(self, clutter: Clutter) -> None:
        """Draw the clutter into the ground texture at the landmarks' grey: world-fixed, seen in
        perspective like the ground (anti-aliased; a texture pixel is 1 / texture_px_per_m m)."""
        s = self.settings
        ppm, half, shift = s.texture_px_per_m, s.ground_half_extent_m, 4

        def px(x: float, y: float) -> tuple[int, int]:  # world (m) -> texture px, fixed point
            return int(round((x + half) * ppm * (1 << shift))), int(round((half - y) * ppm * (1 << shift)))

        for x, y, radius in clutter.discs_m:
            cv2.circle(self.texture, px(x, y), int(round(radius * ppm * (1 << shift))), s.landmark_grey, -1, cv2.LINE_AA, shift)
        for x0, y0, x1, y1, width in clutter.lines_m:
            cv2.line(self.texture, px(x0, y0), px(x1, y1), s.landmark_grey, max(1, int(round(width * ppm))), cv2.LINE_AA, shift)

    def _camera_from_world(self, position_m: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with p_cam = R p_world + t."""
        R_wb = quat_to_matrix(quat)
        R = self.camera.camera_from_body @ R_wb.T
        t = -R @ np.asarray(position_m, dtype=float) - self.camera.camera_from_body @ np.asarray(self.camera.offset_flu_m)
        return R, t

    def render(self, position_m: np.ndarray, quat: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The mono8 frame (H, W) seen from the body pose (position m world, quat body FLU -> world)."""
        cam, s = self.camera, self.settings
        R, t = self._camera_from_world(position_m, quat)
        plane = np.column_stack([R[:, 0], R[:, 1], t])  # (X, Y, 1) on z = 0 -> camera
        H = self._intrinsics @ plane @ self._world_from_texture
        mid = (s.ground_grey_min + s.ground_grey_max) // 2
        img = cv2.warpPerspective(self.texture, H, (cam.width_px, cam.height_px), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=mid).astype(np.float32)
        if s.noisy and rng is None:
            raise ValueError("pixel or point noise needs a seeded rng")
        for centre in self.landmarks:
            shift = rng.normal(0.0, s.point_noise_px, 2) if s.point_noise_px > 0 else np.zeros(2)
            self._draw_disc(img, R, t, centre, shift)
        if s.pixel_noise > 0:
            img += rng.normal(0.0, s.pixel_noise, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def _draw_disc(self, img: np.ndarray, R: np.ndarray, t: np.ndarray, centre: np.ndarray, shift_px: np.ndarray) -> None:
        cam, s = self.camera, self.settings
        outline = (centre + self._circle) @ R.T + t
        if np.any(outline[:, 2] <= 0.02):
            return
        u = cam.fx_px * outline[:, 0] / outline[:, 2] + cam.cx_px + shift_px[0]
        v = cam.fy_px * outline[:, 1] / outline[:, 2] + cam.cy_px + shift_px[1]
        x0, y0 = int(np.floor(u.min())) - 1, int(np.floor(v.min())) - 1
        x1, y1 = int(np.ceil(u.max())) + 2, int(np.ceil(v.max())) + 2
        x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, cam.width_px), min(y1, cam.height_px)
        if x0c >= x1c or y0c >= y1c:
            return
        ss, shift = s.supersample, 8
        patch = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
        # fine-pixel centre of coarse pixel i is ss*i + (ss-1)/2
        fine = np.column_stack([(u - x0) * ss + (ss - 1) / 2, (v - y0) * ss + (ss - 1) / 2])
        cv2.fillPoly(patch, [np.rint(fine * (1 << shift)).astype(np.int32)], 255, cv2.LINE_AA, shift)
        coverage = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        coverage = coverage[y0c - y0 : y1c - y0, x0c - x0 : x1c - x0]
        region = img[y0c:y1c, x0c:x1c]
        region += coverage * (s.landmark_grey - region)
