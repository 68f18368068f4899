"""``ibvs-sitl views``: what the camera of a case sees, with the companion's detections drawn.

For each case, the plant's frame from the start pose and from the goal pose (its full camera
model: lens, blur at rest, noise, the wire's JPEG) and what the companion's extractor makes of
it: markers outlined with their ids, or the landmark discs it kept (green) and the bright blobs
it dropped as clutter (red), and the verdict in the corner. PNG files, one per view.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from companion.vision import Intrinsics, PointMeasurement, TagExtractor, extractor_for
from ibvs_sitl.case import Case
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from sitl_plant.plant import Plant

__all__ = ["camera_views"]

_GREEN, _RED, _YELLOW = (60, 200, 60), (40, 40, 230), (40, 220, 240)


def camera_views(case: Case, out: Path) -> list[Path]:
    """Write ``<case>-start.png`` and ``<case>-goal.png`` into ``out``; their paths."""
    plant_config, companion = plant_config_for(case), companion_config_for(case)
    renderer = Plant(plant_config).renderer
    cam = companion.camera
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for label, pose in (("start", case.start), ("goal", case.goal)):
        rng = np.random.default_rng((case.info.seed, label == "goal"))
        image = renderer.render(np.array(pose.position_m), pose.quat, rng)
        if plant_config.frames.encoding == "jpeg":
            ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, plant_config.frames.jpeg_quality])
            image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        intrinsics = Intrinsics(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.distortion, cam.distortion_model)
        extractor = extractor_for(intrinsics, companion.detection)
        result = extractor.measure(image, 0)
        zoom = 2 if image.shape[1] < 640 else 1  # small frames drawn at twice the size, pixels kept square
        picture = cv2.cvtColor(cv2.resize(image, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
        if isinstance(extractor, TagExtractor):
            _draw_markers(picture, extractor, image, zoom)
        else:
            _draw_blobs(picture, extractor, image, zoom)
        verdict = (f"{len(result.points)} landmarks" if isinstance(result, PointMeasurement) else f"rejected: {result.reason}")
        caption = f"{case.info.name} {label}, {pose.position_m[2]:g} m up: {verdict}"
        scale = max(0.4, picture.shape[1] / 900)
        cv2.putText(picture, caption[:90], (6, int(18 * scale / 0.5)), cv2.FONT_HERSHEY_SIMPLEX, scale, _YELLOW, 1, cv2.LINE_AA)
        path = out / f"{case.info.name}-{label}.png"
        cv2.imwrite(str(path), picture)
        written.append(path)
    return written


def _at(pixels: np.ndarray, zoom: int) -> np.ndarray:
    """Frame pixels -> the drawing's fixed-point (4 fractional bits) coordinates."""
    return np.rint((np.asarray(pixels) * zoom + (zoom - 1) / 2) * 16).astype(np.int32)


def _draw_markers(picture: np.ndarray, extractor: TagExtractor, image: np.ndarray, zoom: int) -> None:
    corners, _ = extractor.tracker.detect(image)
    for marker_id, quad in zip(extractor.tracker.ids, corners):
        cv2.polylines(picture, [_at(quad, zoom)], True, _GREEN, 1, cv2.LINE_AA, 4)
        x, y = quad.mean(axis=0) * zoom
        cv2.putText(picture, str(marker_id), (int(x) - 4, int(y) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, _GREEN, 1, cv2.LINE_AA)


def _draw_blobs(picture: np.ndarray, extractor, image: np.ndarray, zoom: int) -> None:
    every = extractor.detector.detect(image)
    kept = extractor.tracker.last if extractor.tracker.last is not None else np.zeros((0, 2))
    for centre in every:
        is_kept = len(kept) and np.min(np.hypot(*(kept - centre).T)) < 1e-6
        cv2.circle(picture, tuple(_at(centre, zoom)), 7 * zoom * 16, _GREEN if is_kept else _RED, 1, cv2.LINE_AA, 4)
