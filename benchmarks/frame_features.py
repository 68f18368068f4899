"""Frame -> features: the companion's per-frame cost at 320x240, 640x480 and 1280x720.

    python benchmarks/frame_features.py [FRAMES]

Renders a Case 1-like descent (the plant's renderer, 2 px noise, the camera scaled to each
resolution), then times on the same frames: the whole-image detector (the baseline), and the
companion's FeatureExtractor (tracking in a window, detection + undistortion). Prints the machine,
median and p99 (ms) and the ratio to the baseline, and checks that both give the same centroids.
Then the same for case1-tags' AprilTags at 640x480 (through its lens, blur, noise and JPEG):
OpenCV's whole-image marker detection against the companion's TagExtractor (tracked window,
undistortion, centres), and the plant's realistic render per frame.
"""

import dataclasses
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.detection import BlobDetector, BlobTracker  # noqa: E402
from ibvs_common.frames import quat_from_euler  # noqa: E402
from companion.vision import FeatureExtractor, Intrinsics  # noqa: E402
from ibvs_sitl.case import load_case  # noqa: E402
from sitl_plant.render import Renderer, RenderSettings  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SIZES = ((320, 240), (640, 480), (1280, 720))


def frames_of(case, width, height, count):
    cam = case.camera
    scale = width / cam.width_px
    camera = dataclasses.replace(cam, width_px=width, height_px=height, fx_px=cam.fx_px * scale, fy_px=cam.fy_px * scale,
                                 cx_px=(width - 1) / 2, cy_px=(height - 1) / 2)
    renderer = Renderer(camera, case.landmarks.array, RenderSettings(pixel_noise=2.0))
    rng = np.random.default_rng(1)
    out = []
    for k in range(count):
        f = k / max(count - 1, 1)  # a descent from 3 m with a drift and a slow yaw, as Case 1's end
        pos = np.array([0.3 * (1 - f), -0.2 * (1 - f), 3.0 - 2.4 * f])
        out.append(renderer.render(pos, quat_from_euler(0.02 * np.sin(7 * f), -0.02 * f, 0.6 * (1 - f)), rng))
    return camera, out


def timed(fn, frames):
    times = []
    for img in frames:
        start = time.perf_counter()
        fn(img)
        times.append((time.perf_counter() - start) * 1e3)
    return np.median(times), np.percentile(times, 99)


def whole_and_tracked(case, width: int, height: int, count: int):
    """Frames of one size; (median, p99) ms of whole-image detection and of the tracking extractor."""
    camera, frames = frames_of(case, width, height, count)
    detector = BlobDetector()
    whole = timed(detector.detect, frames)
    extractor = FeatureExtractor(Intrinsics(camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px), detector, 4)
    tracked = timed(lambda img: extractor.measure(img, 0), frames)
    return frames, detector, extractor, whole, tracked


def tag_frames(count: int):
    """case1-tags' camera (640x480 through its lens, blur, noise, JPEG as on the wire) along a
    descent from 3 m to 1 m: (case, frames)."""
    import cv2

    from ibvs_sitl.run_configs import plant_config_for
    from sitl_plant.plant import Plant

    case = load_case(ROOT / "configs" / "cases" / "case1-tags.toml")
    config = plant_config_for(case)
    renderer = Plant(config).renderer
    rng = np.random.default_rng(1)
    out = []
    for k in range(count):
        f = k / max(count - 1, 1)
        pos = np.array([0.5 * (1 - f), 0.5 * (1 - f), 3.0 - 2.0 * f])
        image = renderer.render(pos, quat_from_euler(0.03 * np.sin(7 * f), -0.03 * f, 0.6 * (1 - f)), rng,
                                np.array([-0.2, -0.2, -0.3]), np.array([0.1, 0.0, -0.1]))
        out.append(cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, config.frames.jpeg_quality])[1], 0))
    return case, out


def whole_and_tracked_tags(count: int):
    """(median, p99) ms of whole-image marker detection and of the companion's TagExtractor, and
    the render's own (median, p99) ms per frame, on :func:`tag_frames`."""
    from companion.markers import TagTracker
    from companion.vision import TagExtractor
    from ibvs_sitl.run_configs import plant_config_for
    from sitl_plant.plant import Plant

    case, frames = tag_frames(count)
    cam = case.camera
    whole = TagTracker(case.landmarks.marker, case.landmarks.ids)
    whole_times = timed(lambda img: whole.detector.detectMarkers(img), frames)
    extractor = TagExtractor(Intrinsics(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px, cam.distortion, cam.distortion_model),
                             case.landmarks.marker, case.landmarks.ids)
    tracked = timed(lambda img: extractor.measure(img, 0), frames)
    renderer = Plant(plant_config_for(case)).renderer
    rng = np.random.default_rng(2)
    render = timed(lambda pos: renderer.render(pos, quat_from_euler(0.02, 0.01, 0.3), rng, np.array([0.2, 0, 0]), np.zeros(3)),
                   [np.array([0.1, 0.1, z]) for z in np.linspace(3.0, 1.0, min(count, 60))])
    return whole_times, tracked, extractor.tracker.fallbacks, render


def main() -> int:
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 300
    case = load_case(ROOT / "configs" / "cases" / "case1.toml")
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"{count} frames per size")
    print(f"{'size':>10} {'whole image':>22} {'tracked (extractor)':>22} {'ratio':>7} {'fallbacks':>9}")
    for width, height in SIZES:
        frames, detector, extractor, whole, tracked = whole_and_tracked(case, width, height, count)
        tracker = BlobTracker(detector, 4)
        worst = max(float(np.abs(tracker.detect(img) - detector.detect(img)).max()) for img in frames)
        print(f"{width}x{height:<5} {whole[0]:8.3f} / {whole[1]:6.3f} ms     {tracked[0]:8.3f} / {tracked[1]:6.3f} ms  "
              f"{tracked[0] / whole[0]:6.2f}x {extractor.tracker.fallbacks:>9}   (median / p99; centroids differ by {worst:.1e} px)")
    whole, tracked, fallbacks, render = whole_and_tracked_tags(count)
    print(f"{'640x480 tags':>10} {whole[0]:8.3f} / {whole[1]:6.3f} ms     {tracked[0]:8.3f} / {tracked[1]:6.3f} ms  "
          f"{tracked[0] / whole[0]:6.2f}x {fallbacks:>9}   (case1-tags' AprilTags; the render: {render[0]:.1f} / {render[1]:.1f} ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
