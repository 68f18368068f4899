"""Fiducial landmarks: the plant's AprilTags found by the companion, by identity, through clutter.

Frames are the plant's renders of ``case1-tags`` (its lens, blur, noise, JPEG); the points are
checked against the camera's ideal projection of the markers' centres.
"""


import cv2
import numpy as np
import pytest

from companion.detection import DetectionConfig
from companion.markers import marker_centres
from companion.vision import FeatureExtractor, Intrinsics, PointMeasurement, Rejected, TagExtractor
from ibvs_common.frames import quat_from_euler
from ibvs_sitl.case import load_case
from ibvs_sitl.run_configs import plant_config_for
from sitl_plant.render import Renderer
from sitl_plant.tags import TagPainter
from sitl_plant.world import Clutter, Landmarks
from tests.conftest import CASES


@pytest.fixture(scope="module")
def tags_case():
    return load_case(CASES / "case1-tags.toml")


def _intrinsics(camera):
    return Intrinsics(camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, camera.distortion, camera.distortion_model)


def _renderer(case, landmarks=None, clutter=Clutter()):
    config = plant_config_for(case)
    return Renderer(config.camera, landmarks or case.landmarks, config.render, clutter)


def _jpeg(image, quality=85):
    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_GRAYSCALE)


def test_the_diagonals_meet_at_the_image_of_the_centre_under_any_homography():
    rng = np.random.default_rng(3)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1.0]])
    for _ in range(20):
        H = np.eye(3) + rng.normal(0, 0.2, (3, 3))
        quad = np.column_stack([square, np.ones(4)]) @ H.T
        centre = H @ [0, 0, 1.0]
        assert np.allclose(marker_centres((quad[:, :2] / quad[:, 2:])[None]), centre[:2] / centre[2], atol=1e-9)


@pytest.mark.parametrize("height_m", [3.0, 2.0, 1.0])
def test_tags_seen_through_the_lens_with_blur_noise_and_jpeg_give_the_markers_centres(tags_case, height_m):
    renderer = _renderer(tags_case)
    extractor = TagExtractor(_intrinsics(tags_case.camera), "apriltag_36h11", (0, 1, 2, 3))
    position, quat = np.array([0.3, 0.2, height_m]), quat_from_euler(0.06, -0.04, 0.5)
    image = renderer.render(position, quat, np.random.default_rng(7), np.array([0.4, -0.3, -0.5]), np.array([0.5, 0.3, 0.4]))
    result = extractor.measure(_jpeg(image), 0)
    assert isinstance(result, PointMeasurement), result
    ideal = tags_case.camera.normalized(tags_case.landmarks.array, position, quat)
    assert np.abs(result.points - ideal).max() * tags_case.camera.fx_px < 0.45  # px, at 21-64 px markers


def test_unknown_and_duplicate_ids_are_ignored_and_a_missing_marker_is_named(tags_case):
    marks = tags_case.landmarks
    extra = _renderer(tags_case)
    # a stranger (id 7), and id 9 twice
    extra.tags = TagPainter(marks.marker, (0, 1, 2, 3, 7, 9, 9), np.array([*marks.points_m, (0.9, -0.5, 0), (-0.9, 0.5, 0),
                                                                             (0.8, 0.6, 0)]), marks.tag_size_m)
    pose = (np.array([0.0, 0.0, 2.0]), quat_from_euler(0.0, 0.0, 0.2))
    clean = TagExtractor(_intrinsics(tags_case.camera), "apriltag_36h11", (0, 1, 2, 3))
    a = clean.measure(_renderer(tags_case).render(*pose, np.random.default_rng(1)), 0)
    busy = TagExtractor(_intrinsics(tags_case.camera), "apriltag_36h11", (0, 1, 2, 3))
    b = busy.measure(extra.render(*pose, np.random.default_rng(1)), 0)
    assert isinstance(b, PointMeasurement) and np.abs(a.points - b.points).max() * 266 < 0.02  # px
    assert busy.tracker.ignored == 3
    twice = TagExtractor(_intrinsics(tags_case.camera), "apriltag_36h11", (0, 1, 2, 9))
    rejected = twice.measure(extra.render(*pose, np.random.default_rng(1)), 0)
    assert isinstance(rejected, Rejected) and "marker 9 not seen" in rejected.reason and "id 9 seen 2 times" in rejected.reason


def _flight(steps=24):
    """A pass at 1.2 m over the markers that brings a bright disc and a painted line into the
    markers' window: poses (position m, quat) sliding 1.4 m along x."""
    return [(np.array([-0.7 + 1.4 * k / (steps - 1), 0.1, 1.2]), quat_from_euler(0.03, 0.0, 0.1)) for k in range(steps)]


DISTRACTORS = Clutter(discs_m=((0.9, 0.1, 0.05), (0.75, -0.2, 0.05)), lines_m=((1.2, -1.0, 1.2, 1.0, 0.05),))


def test_a_bright_distractor_entering_the_view_in_flight_leaves_the_tag_points_as_they_were(tags_case):
    clean, busy = _renderer(tags_case), _renderer(tags_case, clutter=DISTRACTORS)
    intrinsics = _intrinsics(tags_case.camera)
    on_clean, on_busy = (TagExtractor(intrinsics, "apriltag_36h11", (0, 1, 2, 3)) for _ in range(2))
    for k, (position, quat) in enumerate(_flight()):
        a = on_clean.measure(clean.render(position, quat, np.random.default_rng(k)), 0)
        b = on_busy.measure(busy.render(position, quat, np.random.default_rng(k)), 0)
        assert isinstance(a, PointMeasurement) and isinstance(b, PointMeasurement)
        assert np.abs(a.points - b.points).max() * intrinsics.fx < 0.02  # px


def test_the_blob_extractor_keeps_the_discs_while_landmark_sized_distractors_cross_its_window(case1):
    # a pass over case 1's discs at 0.72 m: two discs of the landmarks' size come into view from the
    # first frames on and into the tracked window (the size rule cannot tell them: without a track,
    # a frame showing them would be rejected as ambiguous); the track's nearest-neighbour gate keeps
    # the landmarks, and every frame gives the clean frame's points
    near = Clutter(discs_m=((0.42, 0.0, 0.05), (0.45, -0.12, 0.05)))
    discs = Renderer(case1.camera, case1.landmarks.array, clutter=near)
    clean = Renderer(case1.camera, case1.landmarks.array)
    config = DetectionConfig()
    on_clean = FeatureExtractor(Intrinsics(133.0, 133.0, 160.0, 120.0), config.detector(), 4)
    on_busy = FeatureExtractor(Intrinsics(133.0, 133.0, 160.0, 120.0), config.detector(), 4)
    kinds = []
    for k in range(24):
        position, quat = np.array([-0.6 + 0.9 * k / 23, 0.0, 0.72]), quat_from_euler(0.0, 0.0, 0.1)
        a, b = on_clean.measure(clean.render(position, quat), 0), on_busy.measure(discs.render(position, quat), 0)
        assert isinstance(a, PointMeasurement)
        kinds.append("same" if isinstance(b, PointMeasurement) and np.abs(a.points - b.points).max() < 1e-9 else "other")
    assert on_busy.tracker.clutter_dropped > 0  # the distractors did enter the window
    assert kinds == ["same"] * len(kinds)


def test_detection_config_names_markers_and_checks_them():
    config = DetectionConfig(method="tags", family="4x4_50", tag_ids=(3, 5, 8), point_count=3)
    assert config.ids == (3, 5, 8)
    with pytest.raises(ValueError, match="unknown marker family 'apriltag_99'"):
        DetectionConfig(method="tags", family="apriltag_99")
    with pytest.raises(ValueError, match="tag_ids names 2 markers, point_count is 4"):
        DetectionConfig(method="tags", tag_ids=(0, 1))
    with pytest.raises(ValueError, match="distinct and in 0-49"):
        DetectionConfig(method="tags", family="4x4_50", tag_ids=(0, 1, 2, 50))
    with pytest.raises(ValueError, match="tag_ids names 3 markers for 4 points"):
        Landmarks(((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1.5, 0)), marker="apriltag_36h11", tag_ids=(0, 1, 2))


def test_a_marker_partly_covered_is_named_missing_and_a_covered_disc_is_measured_off_centre(tags_case, case1):
    # a dark occluder (a leaf, a foot) over a corner of marker 2 (one in its middle, 0.05 m on the
    # 0.24 m marker, is read through: the code corrects it), and over half of a landmark disc
    marks = tags_case.landmarks
    x, y, _ = marks.points_m[2]
    covered = _renderer(tags_case, clutter=Clutter(occluders_m=((x + 0.12, y + 0.12, 0.06),)))
    pose = (np.array([0.0, 0.0, 1.5]), quat_from_euler(0.0, 0.0, 0.1))
    result = TagExtractor(_intrinsics(tags_case.camera), marks.marker, marks.ids).measure(covered.render(*pose, np.random.default_rng(2)), 0)
    assert isinstance(result, Rejected) and "marker 2 not seen" in result.reason, result
    # the blob extractor still sees four blobs: the covered disc's point is the visible half's
    # centroid, 4 r / (3 pi) = 0.42 radii off (5.6 px at 0.5 m): a bias, not a rejection
    dx, dy, _ = case1.landmarks.points_m[0]
    half = Renderer(case1.camera, case1.landmarks.array, clutter=Clutter(occluders_m=((dx - 0.05, dy, 0.05),)))
    clean = Renderer(case1.camera, case1.landmarks.array)
    goal = (np.array(case1.goal.position_m), case1.goal.quat)
    intrinsics = Intrinsics(133.0, 133.0, 160.0, 120.0)
    a = FeatureExtractor(intrinsics, DetectionConfig().detector(), 4).measure(clean.render(*goal), 0)
    b = FeatureExtractor(intrinsics, DetectionConfig().detector(), 4).measure(half.render(*goal), 0)
    assert isinstance(b, PointMeasurement)
    shift_px = np.sort(np.linalg.norm(b.points - a.points, axis=1) * 133.0)
    assert shift_px[:3].max() < 0.01 and 3.0 < shift_px[3] < 7.0, shift_px
