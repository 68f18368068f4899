"""OpenCV rendering of the downward camera: a textured ground plane with white landmark discs or
fiducial markers, seen through the lens, over the exposure, by the sensor.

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

A real camera's picture, each part off by default (the paper's cases stay ideal):
``[landmarks] marker`` draws AprilTag / ArUco markers instead of discs (:mod:`sitl_plant.tags`);
``[camera] distortion`` draws the lens (:mod:`sitl_plant.lens`); ``exposure_s`` integrates the
view over the exposure along the vehicle's motion (the views from ``blur_samples`` poses spread
evenly over an exposure centred on the frame's stamp, moved by the body's velocity and rates,
averaged: :meth:`Renderer._blurred`; as few as keep them 0.5 px apart, so a still view is drawn
once); ``lighting_steps``, ``vignetting``, ``auto_exposure`` and ``full_well_e`` make the
sensor's grey levels (:mod:`sitl_plant.exposure`). ``rolling_shutter_s`` reads the rows out one
after the other over that time, top row first and the middle row at the frame's stamp, each row
seeing the scene from the pose of its own time (:meth:`Renderer._read_out`); 0 is a global shutter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ibvs_common.frames import quat_integrate, quat_to_matrix
from ibvs_common.intrinsics import CameraIntrinsics
from sitl_plant.camera import PinholeCamera
from sitl_plant.exposure import NoisePool, light_at, sensor_noise, vignette
from sitl_plant.lens import Lens
from sitl_plant.tags import TagPainter
from sitl_plant.world import Clutter, Landmarks

__all__ = ["RenderSettings", "Renderer"]

_BLUR_STEP_PX = 0.5
"""The blur's poses are spread at most this far apart in the image (px): finer sampling changes
the mean view by less than its bilinear resampling does."""

_BLUR_MARGIN_PX = 24
"""The picture drawn reaches this far past the view when motion blur moves it (px; 1 m/s and
3 rad/s over 8 ms at 0.5 m move a 133 px focal length's view ~5 px)."""


@dataclass(frozen=True)
class RenderSettings:
    """Landmark disc radius (m), supersampling factor, texture extent (m) / resolution (px/m) /
    seed, landmark and ground grey levels, read noise s.d. (``pixel_noise``, grey levels), point
    noise (px); the real camera's parts: exposure time (s, 0: an instant) and the poses it is
    integrated over, lighting steps ``(time_s, factor)``, vignetting (light lost at the corner, 0-1),
    auto exposure and its speed (share of the log error corrected a frame), full well (electrons
    at grey 255; 0: no shot noise), rolling shutter readout time (s, top row to bottom; 0: global)."""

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
    exposure_s: float = 0.0
    blur_samples: int = 5
    lighting_steps: tuple[tuple[float, float], ...] = ()
    vignetting: float = 0.0
    auto_exposure: bool = False
    auto_exposure_speed: float = 0.3
    full_well_e: float = 0.0
    rolling_shutter_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.landmark_radius_m > 0 or self.supersample < 1 or self.pixel_noise < 0 or self.point_noise_px < 0:
            raise ValueError("landmark_radius_m > 0, supersample >= 1, pixel_noise >= 0, point_noise_px >= 0")
        if not 0 <= self.ground_grey_min < self.ground_grey_max < self.landmark_grey <= 255:
            raise ValueError("need 0 <= ground_grey_min < ground_grey_max < landmark_grey <= 255")
        if not (0 <= self.exposure_s <= 0.1 and 2 <= self.blur_samples <= 32):
            raise ValueError("exposure_s in 0-0.1 s, blur_samples in 2-32")
        if any(len(step) != 2 or not (step[0] >= 0 and 0.01 <= step[1] <= 100) for step in self.lighting_steps):
            raise ValueError("lighting_steps items are [time_s >= 0, factor in 0.01-100]")
        if not (0 <= self.vignetting < 1 and 0 < self.auto_exposure_speed <= 1 and 0 <= self.full_well_e <= 1e7):
            raise ValueError("vignetting in [0, 1), auto_exposure_speed in (0, 1], full_well_e in 0-1e7 electrons")
        if not 0 <= self.rolling_shutter_s <= 0.1:
            raise ValueError("rolling_shutter_s (the rows' readout time) in 0-0.1 s")

    @property
    def noisy(self) -> bool:
        return self.pixel_noise > 0 or self.point_noise_px > 0 or self.full_well_e > 0


class Renderer:
    """Renders frames of ``landmarks`` (:class:`~sitl_plant.world.Landmarks`, or their (N, 3) world
    positions for discs) seen by ``camera``."""

    def __init__(self, camera: PinholeCamera, landmarks: Landmarks | np.ndarray, settings: RenderSettings = RenderSettings(),
                 clutter: Clutter = Clutter()):
        self.camera = camera
        marks = landmarks if isinstance(landmarks, Landmarks) else None
        self.landmarks = marks.array if marks is not None else np.asarray(landmarks, dtype=float)
        self.settings = settings
        self.texture = self._make_texture()
        self._paint(clutter)
        self.occluders = clutter.occluders_m
        half = settings.ground_half_extent_m
        ppm = settings.texture_px_per_m
        # world (X, Y, 1) from texture (u, v, 1): u grows with X, v grows with -Y
        self._world_from_texture = np.array([[1 / ppm, 0, -half], [0, -1 / ppm, half], [0, 0, 1.0]])
        self.lens = Lens(camera) if camera.distortion and any(camera.distortion) else None
        view = self.lens.canvas if self.lens is not None else camera  # the ideal pinhole picture drawn
        # blur and a rolling shutter move the view: draw a margin the moved views take their border from
        self._margin = _BLUR_MARGIN_PX if settings.exposure_s > 0 or settings.rolling_shutter_s > 0 else 0
        m = self._margin
        self.view = CameraIntrinsics(view.fx_px, view.fy_px, view.cx_px + m, view.cy_px + m, view.width_px + 2 * m,
                                     view.height_px + 2 * m)
        self._intrinsics = self.view.matrix
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        self._circle = settings.landmark_radius_m * np.column_stack([np.cos(angles), np.sin(angles), np.zeros(48)])
        self.tags = None
        if marks is not None and marks.tags:
            self.tags = TagPainter(marks.marker, marks.ids, marks.array, marks.tag_size_m, settings.landmark_grey, settings.supersample)
        self._vignette = (vignette(camera.width_px, camera.height_px, camera.cx_px, camera.cy_px, settings.vignetting)
                          if settings.vignetting > 0 else None)
        self._noise = NoisePool(settings.texture_seed) if settings.full_well_e > 0 or settings.pixel_noise > 0 else None
        self._pixels: tuple[np.ndarray, np.ndarray] | None = None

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

    def render(self, position_m: np.ndarray, quat: np.ndarray, rng: np.random.Generator | None = None,
               velocity_m_s: np.ndarray | None = None, omega_rad_s: np.ndarray | None = None, time_s: float = 0.0,
               gain: float = 1.0) -> np.ndarray:
        """The mono8 frame (H, W) seen from the body pose (position m world, quat body FLU -> world)
        at ``time_s`` (s, the middle of the exposure) with the sensor's ``gain``; with an exposure
        time, the body's velocity (m/s, world) and rates (rad/s, body FLU) move the view over it."""
        s = self.settings
        if s.noisy and rng is None:
            raise ValueError("pixel or point noise needs a seeded rng")
        shifts = (rng.normal(0.0, s.point_noise_px, (len(self.landmarks), 2)) if s.point_noise_px > 0
                  else np.zeros((len(self.landmarks), 2)))
        img = self._scene(position_m, quat, shifts)
        if s.exposure_s > 0 and velocity_m_s is not None and omega_rad_s is not None:
            img = self._blurred(img, position_m, quat, np.asarray(velocity_m_s, dtype=float), omega_rad_s)
        if s.rolling_shutter_s > 0 and velocity_m_s is not None and omega_rad_s is not None:
            img = self._read_out(img, position_m, quat, np.asarray(velocity_m_s, dtype=float), omega_rad_s)
        elif self.lens is not None:
            img = self.lens.distort(img, self._margin)
        elif self._margin:
            img = img[self._margin:-self._margin, self._margin:-self._margin]
        light = gain * light_at(s.lighting_steps, time_s)
        if light != 1.0:
            img *= np.float32(light)
        if self._vignette is not None:
            img *= self._vignette
        if s.full_well_e > 0:
            img = sensor_noise(img, s.full_well_e, s.pixel_noise, self._noise.normal(img.shape, rng))
        elif s.pixel_noise > 0:
            img += np.float32(s.pixel_noise) * self._noise.normal(img.shape, rng)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def _blurred(self, img: np.ndarray, position_m: np.ndarray, quat: np.ndarray, velocity_m_s: np.ndarray,
                 omega_rad_s: np.ndarray) -> np.ndarray:
        """The mean of the views from ``blur_samples`` poses spread over the exposure (centred on
        this one, moved at the body's velocity and rates). Everything drawn lies on the ground
        plane, so each view is this one moved by the plane's homography between the two poses:
        exact but for the canvas border (repeated) and the bilinear resampling."""
        s = self.settings
        K = self._intrinsics
        plane_from_image = np.linalg.inv(K @ self._plane_to_camera(position_m, quat))

        def moved(dt: float) -> np.ndarray:  # the view dt (s) from the stamp, from this one
            return K @ self._plane_to_camera(position_m + velocity_m_s * dt, quat_integrate(quat, omega_rad_s, dt)) @ plane_from_image

        # as many poses as keep them <= _BLUR_STEP_PX apart, at most blur_samples: none for a
        # still view, where the mean of the views is this one
        samples = min(s.blur_samples, math.ceil(self._travel_px(moved(-s.exposure_s / 2), moved(s.exposure_s / 2)) / _BLUR_STEP_PX))
        if samples <= 1:
            return img
        total = np.zeros_like(img)
        for dt in ((np.arange(samples) + 0.5) / samples - 0.5) * s.exposure_s:
            total += cv2.warpPerspective(img, moved(dt), (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE)
        return total / np.float32(samples)

    def _read_out(self, img: np.ndarray, position_m: np.ndarray, quat: np.ndarray, velocity_m_s: np.ndarray,
                  omega_rad_s: np.ndarray) -> np.ndarray:
        """The camera's picture (H, W) from the view at the stamp (:attr:`view`), each output row
        read at its own time, through the lens if there is one. Row v sees the plane point X that
        the pose of its time puts at its canvas pixel p; the stamp's view shows X at
        ``M_v p`` with ``M_v = (K P_0) (K P_v)^-1``. ``M_v`` is exact at 9 rows spread over the frame and
        linear between them (the motion over a readout of tens of ms is smooth)."""
        s, cam = self.settings, self.camera
        K = self._intrinsics
        stamp_view = K @ self._plane_to_camera(position_m, quat)
        knots = np.linspace(0, cam.height_px - 1, 9)
        moved = []
        for row in knots:
            dt = (row / (cam.height_px - 1) - 0.5) * s.rolling_shutter_s
            M = stamp_view @ np.linalg.inv(K @ self._plane_to_camera(position_m + velocity_m_s * dt, quat_integrate(quat, omega_rad_s, dt)))
            moved.append((M / M[2, 2]).ravel())
        rows = np.arange(cam.height_px)
        M = np.array([np.interp(rows, knots, entry) for entry in np.array(moved).T], dtype=np.float32)[:, :, None]  # (9, H, 1)
        px, py = self._canvas_pixels()
        w = M[6] * px + M[7] * py + M[8]
        x = (M[0] * px + M[1] * py + M[2]) / w
        y = (M[3] * px + M[4] * py + M[5]) / w
        return cv2.remap(img, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _canvas_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) float32 x and y: where each output pixel looks in :attr:`view` (the lens's map,
        or the pixel itself, moved by the blur margin)."""
        if self._pixels is None:
            m, cam = self._margin, self.camera
            if self.lens is not None:
                self._pixels = (self.lens.map_x + m, self.lens.map_y + m)
            else:
                ys, xs = np.mgrid[0 : cam.height_px, 0 : cam.width_px].astype(np.float32)
                self._pixels = (xs + m, ys + m)
        return self._pixels

    def _travel_px(self, first: np.ndarray, last: np.ndarray) -> float:
        """How far (px) the view's corners and centre move between two homographies of it."""
        w, h = self.view.width_px - 1, self.view.height_px - 1
        points = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1], [w / 2, h / 2, 1]], dtype=float).T
        a, b = first @ points, last @ points
        return float(np.max(np.hypot(*(a[:2] / a[2] - b[:2] / b[2]))))

    def _plane_to_camera(self, position_m: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(3, 3): world (X, Y, 1) on z = 0 -> camera coordinates."""
        R, t = self._camera_from_world(position_m, quat)
        return np.column_stack([R[:, 0], R[:, 1], t])

    def _scene(self, position_m: np.ndarray, quat: np.ndarray, shifts_px: np.ndarray) -> np.ndarray:
        """The ideal pinhole picture (float32, of :attr:`view`): ground, clutter, landmarks."""
        view, s = self.view, self.settings
        R, t = self._camera_from_world(position_m, quat)
        plane = np.column_stack([R[:, 0], R[:, 1], t])  # (X, Y, 1) on z = 0 -> camera
        H = self._intrinsics @ plane @ self._world_from_texture
        mid = (s.ground_grey_min + s.ground_grey_max) // 2
        img = cv2.warpPerspective(self.texture, H, (view.width_px, view.height_px), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=mid).astype(np.float32)
        if self.tags is not None:
            self.tags.paint(img, self._intrinsics, R, t)
        else:
            for centre, shift in zip(self.landmarks, shifts_px):
                self._draw_disc(img, R, t, centre, shift)
        for x, y, radius in self.occluders:  # over the landmarks: a leaf, a shadow's edge, a foot
            self._draw_disc(img, R, t, np.array([x, y, 0.0]), np.zeros(2), radius, self.settings.ground_grey_min)
        return img

    def _draw_disc(self, img: np.ndarray, R: np.ndarray, t: np.ndarray, centre: np.ndarray, shift_px: np.ndarray,
                   radius_m: float | None = None, grey: float | None = None) -> None:
        """A flat disc on the ground (a landmark's: its radius and grey unless given) into ``img``."""
        cam, s = self.view, self.settings
        circle = self._circle if radius_m is None else self._circle * (radius_m / s.landmark_radius_m)
        grey = s.landmark_grey if grey is None else grey
        outline = (centre + circle) @ R.T + t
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
        region += coverage * (grey - region)
