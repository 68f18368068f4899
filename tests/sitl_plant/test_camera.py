"""Pinhole camera projection of ground landmarks."""

import math

import numpy as np
import pytest

from ibvs_common.frames import quat_from_euler
from sitl_plant.camera import PinholeCamera

CAM = PinholeCamera(fx_px=133.0, fy_px=133.0, cx_px=160.0, cy_px=120.0, width_px=320, height_px=240)


def test_point_below_projects_to_the_principal_point():
    px = CAM.observe(np.array([[0.3, -0.2, 0.0]]), np.array([0.3, -0.2, 2.0]), quat_from_euler(0, 0, 0.4))
    np.testing.assert_allclose(px, [[160.0, 120.0]], atol=1e-12)


def test_camera_axes_are_forward_and_right_of_the_body():
    level = quat_from_euler(0, 0, 0)
    # a point 1 m ahead (+x world) and 2 m below: camera x = +0.5
    np.testing.assert_allclose(CAM.normalized(np.array([[1.0, 0, 0]]), np.array([0, 0, 2.0]), level), [[0.5, 0.0]])
    # a point 1 m to the left (+y world): camera y (right) = -0.5
    np.testing.assert_allclose(CAM.normalized(np.array([[0, 1.0, 0]]), np.array([0, 0, 2.0]), level), [[0.0, -0.5]])
    # yawed +90 deg, the world +y point is straight ahead
    yawed = quat_from_euler(0, 0, 0.5 * math.pi)
    np.testing.assert_allclose(CAM.normalized(np.array([[0, 1.0, 0]]), np.array([0, 0, 2.0]), yawed), [[0.5, 0.0]], atol=1e-12)


def test_offset_camera_sees_from_its_own_position():
    cam = PinholeCamera(offset_flu_m=(0.1, 0.0, -0.05))
    pts = cam.points_in_camera(np.array([[0.1, 0.0, 0.0]]), np.array([0, 0, 1.0]), quat_from_euler(0, 0, 0))
    np.testing.assert_allclose(pts, [[0.0, 0.0, 0.95]], atol=1e-12)


def test_pixels_round_trip_and_view_check():
    pts = np.array([[0.1, -0.2], [1.5, 0.0], [np.nan, 0.0]])
    px = CAM.to_pixels(pts)
    np.testing.assert_allclose(CAM.to_normalized(px[:1]), pts[:1])
    assert CAM.in_view(px).tolist() == [True, False, False]


def test_points_behind_the_camera_are_nan():
    pts = CAM.normalized(np.array([[0, 0, 3.0]]), np.array([0, 0, 2.0]), quat_from_euler(0, 0, 0))
    assert np.isnan(pts).all()


def test_noise_needs_a_seeded_rng_and_is_reproducible():
    args = (np.array([[0.0, 0.0, 0.0]]), np.array([0, 0, 1.0]), quat_from_euler(0, 0, 0))
    with pytest.raises(ValueError, match="seeded"):
        CAM.observe(*args, noise_px=2.0)
    a = CAM.observe(*args, noise_px=2.0, rng=np.random.default_rng(3))
    b = CAM.observe(*args, noise_px=2.0, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)


def test_figure_tracks_points_across_frames_whatever_their_order():
    from ibvs_sitl.figure import track_points

    base = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    frames = np.array([base + 0.01 * k for k in range(5)])
    shuffled = frames.copy()
    shuffled[2] = shuffled[2][[3, 1, 0, 2]]
    shuffled[4] = shuffled[4][[2, 0, 3, 1]]
    np.testing.assert_allclose(track_points(shuffled), frames)
