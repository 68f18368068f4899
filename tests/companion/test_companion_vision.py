"""The companion's camera path: detection accuracy on rendered frames, rejections, and teach."""

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from companion.config import TargetConfig
from companion.detection import BlobDetector
from ibvs_common.frames import quat_from_euler
from companion.moments import point_features
from companion.vision import FeatureExtractor, Intrinsics, PointMeasurement, Rejected
from sitl_plant.render import Renderer
from tests.processes import free_port, free_tcp_port, plant_args, running

POINT_A = Path(__file__).parents[1] / "cases" / "point_a.toml"


@pytest.fixture
def extractor(case1):
    cam = case1.camera
    return FeatureExtractor(Intrinsics(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px), BlobDetector(), 4)


def test_detected_centroids_are_within_0_3_px_of_the_projection(case1):
    renderer = Renderer(case1.camera, case1.landmarks.array)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(60):
        pos = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0.5, 5.5)])
        q = quat_from_euler(*rng.uniform(-0.02, 0.02, 2), rng.uniform(-np.pi, np.pi))
        expected = case1.camera.observe(case1.landmarks.array, pos, q)
        if not case1.camera.in_view(expected).all():
            continue
        found = BlobDetector().detect(renderer.render(pos, q))
        assert len(found) == 4
        worst = max(worst, np.linalg.norm(expected[:, None] - found[None], axis=2).min(axis=1).max())
    assert worst < 0.3


def test_features_at_the_goal_match_the_desired_features(case1, extractor):
    image = Renderer(case1.camera, case1.landmarks.array).render(np.array(case1.goal.position_m), case1.goal.quat)
    result = extractor.measure(image, 0)
    assert isinstance(result, PointMeasurement)
    desired = case1.desired_features()
    np.testing.assert_allclose(point_features(result.points, desired.z_star_m, desired.a_star), desired.s_star, atol=1e-3)


def test_frames_with_a_missing_or_an_extra_blob_are_rejected(case1, extractor):
    landmarks = case1.landmarks.array
    pose = (np.array([0.02, -0.01, 1.0]), quat_from_euler(0, 0, 0.2))
    missing = Renderer(case1.camera, landmarks[:3]).render(*pose)
    extra = Renderer(case1.camera, np.vstack([landmarks, [[0.3, -0.25, 0.0]]])).render(*pose)
    for image, word in ((missing, "missing"), (extra, "extra")):
        result = extractor.measure(image, 7)
        assert isinstance(result, Rejected) and result.reason.startswith(word) and result.stamp_ns == 7
    blank = np.full((240, 320), 60, np.uint8)
    assert isinstance(extractor.measure(blank, 0), Rejected)


def test_a_bright_disc_entering_the_tracked_view_in_flight_leaves_the_landmark_points_as_they_were(case1, extractor):
    # before clutter rejection, every frame with the fifth disc in the tracking window (or the whole
    # image) was "extra landmark": the features went stale and the vehicle landed; now the tracker
    # keeps the blob nearest to each landmark it followed
    landmarks = case1.landmarks.array
    plain = Renderer(case1.camera, landmarks)
    span = np.ptp(landmarks[:, :2], axis=0).max()
    cluttered = Renderer(case1.camera, np.vstack([landmarks, [[landmarks[:, 0].max() + 0.3 * span, 0.0, 0.0]]]))
    intr = extractor.intrinsics
    for k in range(30):  # a descent towards the goal; the fifth disc is in the window from the first frame on
        pose = (np.array([0.05 * (1 - k / 29), -0.03, 1.6 - 0.03 * k]), quat_from_euler(0.0, 0.0, 0.1))
        renderer = plain if k == 0 else cluttered  # the track is taken on a clean first frame
        result = extractor.measure(renderer.render(*pose), k)
        assert isinstance(result, PointMeasurement), result
        expected = intr.normalize(BlobDetector().detect(plain.render(*pose)))
        np.testing.assert_allclose(result.points, expected, atol=1e-9)
        if k > 0:
            assert len(BlobDetector().detect(cluttered.render(*pose))) == 5  # the distractor is in view
    assert extractor.tracker.clutter_dropped == 29


def test_without_a_track_a_white_line_is_dropped_but_an_extra_disc_is_not_guessed(case1, extractor):
    import cv2

    pose = (np.array([0.02, -0.01, 1.0]), quat_from_euler(0, 0, 0.2))
    image = Renderer(case1.camera, case1.landmarks.array).render(*pose)
    lined = cv2.line(image.copy(), (10, 200), (300, 215), 255, 3)  # a painted line across the field
    result = extractor.measure(lined, 1)
    assert isinstance(result, PointMeasurement)
    np.testing.assert_allclose(result.points, extractor.measure(image, 2).points, atol=1e-9)
    fresh = FeatureExtractor(extractor.intrinsics, BlobDetector(), 4)  # no track: one disc too many
    extra = Renderer(case1.camera, np.vstack([case1.landmarks.array, [[0.3, -0.25, 0.0]]])).render(*pose)
    rejected = fresh.measure(extra, 3)
    assert isinstance(rejected, Rejected) and "5 of them disc-like of one size and no track" in rejected.reason, rejected
    # a specular spot (a tenth of a landmark's area) and a plate (25x) are told from them by size
    spotted = cv2.circle(image.copy(), (40, 40), 2, 255, -1)
    plated = cv2.circle(spotted, (270, 200), 30, 255, -1)
    kept = FeatureExtractor(extractor.intrinsics, BlobDetector(), 4).measure(plated, 4)
    assert isinstance(kept, PointMeasurement), kept
    np.testing.assert_allclose(kept.points, extractor.measure(image, 5).points, atol=1e-9)


def test_undistortion_inverts_the_plumb_bob_model():
    import cv2

    intr = Intrinsics(300.0, 300.0, 320.0, 240.0, (-0.2, 0.05, 0.001, -0.001, 0.0))
    normalized = np.array([[0.1, -0.2], [-0.3, 0.25], [0.0, 0.0]])
    pixels, _ = cv2.projectPoints(np.column_stack([normalized, np.ones(3)]), np.zeros(3), np.zeros(3), intr.matrix,
                                  np.array(intr.distortion))
    np.testing.assert_allclose(intr.normalize(pixels.reshape(-1, 2)), normalized, atol=1e-6)


@pytest.mark.process
def test_teach_on_the_plants_view_at_point_a_reproduces_the_configured_target(tmp_path):
    zenoh_port = free_tcp_port()
    out = tmp_path / "target.toml"
    with running(plant_args(free_port(), zenoh_port, "--case", str(POINT_A))):
        proc = subprocess.run([sys.executable, "-m", "companion.daemon", "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}",
                               "teach", "--out", str(out), "--frames", "10"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    taught = tomllib.loads(out.read_text())["target"]
    configured = TargetConfig()
    np.testing.assert_allclose(taught["s_star"], configured.s_star, atol=1e-3)
    assert taught["a_star"] == pytest.approx(configured.a_star, rel=1e-3)
