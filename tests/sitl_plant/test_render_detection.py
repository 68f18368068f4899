"""Rendered landmark discs are found by the detector where the camera model projects them."""

import numpy as np
import pytest

from companion.detection import BlobDetector
from ibvs_common.frames import quat_from_euler
from sitl_plant.render import Renderer, RenderSettings


def _errors(case, renderer, position, quat):
    expected = case.camera.observe(case.landmarks.array, np.asarray(position, float), quat)
    found = BlobDetector().detect(renderer.render(np.asarray(position, float), quat))
    assert found.shape == expected.shape
    return np.linalg.norm(expected[:, None] - found[None], axis=2).min(axis=1)


def test_centroids_match_projection_over_random_level_views(case1):
    renderer = Renderer(case1.camera, case1.landmarks.array)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(40):
        pos = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 5.5))
        worst = max(worst, _errors(case1, renderer, pos, quat_from_euler(*rng.uniform(-0.03, 0.03, 2), rng.uniform(-3, 3))).max())
    assert worst < 0.3


def test_centroids_match_projection_when_tilted(case1):
    renderer = Renderer(case1.camera, case1.landmarks.array)
    assert _errors(case1, renderer, (0.1, -0.1, 2.0), quat_from_euler(0.2, -0.15, 0.5)).max() < 0.5


def test_frames_are_mono8_of_the_configured_size_and_noise_is_seeded(case1):
    renderer = Renderer(case1.camera, case1.landmarks.array, RenderSettings(pixel_noise=3.0))
    pose = (np.array([0.0, 0.0, 1.0]), quat_from_euler(0, 0, 0))
    a = renderer.render(*pose, rng=np.random.default_rng(1))
    b = renderer.render(*pose, rng=np.random.default_rng(1))
    assert a.dtype == np.uint8 and a.shape == (case1.camera.height_px, case1.camera.width_px)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="seeded"):
        renderer.render(*pose)


def test_ground_texture_never_reaches_the_detection_threshold(case1):
    renderer = Renderer(case1.camera, np.array([[50.0, 50.0, 0.0]] * 3))  # landmarks far out of view
    img = renderer.render(np.array([0.0, 0.0, 1.0]), quat_from_euler(0, 0, 0))
    assert img.max() < BlobDetector().threshold
    assert len(BlobDetector().detect(img)) == 0


def test_tracking_in_a_window_finds_the_whole_images_centroids_and_falls_back_when_the_view_jumps(case1):
    from companion.detection import BlobTracker

    renderer = Renderer(case1.camera, case1.landmarks.array, RenderSettings(pixel_noise=2.0))
    detector, rng = BlobDetector(), np.random.default_rng(4)
    tracker = BlobTracker(detector, 4)
    for k in range(60):  # a descent with drift and yaw, 30 Hz-like steps
        f = k / 59
        img = renderer.render(np.array([0.3 * (1 - f), -0.2 * (1 - f), 3.0 - 2.4 * f]), quat_from_euler(0.0, 0.0, 0.6 * (1 - f)), rng)
        np.testing.assert_allclose(tracker.detect(img), detector.detect(img), rtol=0, atol=1e-9)  # float rounding only
    assert tracker.fallbacks == 0 and tracker.window is not None
    jumped = renderer.render(np.array([1.0, 1.0, 2.0]), quat_from_euler(0.0, 0.0, 0.0), rng)  # the landmarks far off the window
    np.testing.assert_allclose(tracker.detect(jumped), detector.detect(jumped), rtol=0, atol=1e-9)
    assert tracker.fallbacks == 1
    blank = np.zeros_like(jumped)
    assert len(tracker.detect(blank)) == 0 and tracker.window is None  # lost: the next frame searches all of it
