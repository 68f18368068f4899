"""What a real vehicle gets wrong that the companion must live with: the flight controller's
attitude estimate (bias and correlated noise) and the camera's mounting."""

import math

import numpy as np
import pytest

from ibvs_common.frames import quat_from_euler, quat_multiply, quat_to_matrix
from sitl_plant.attitude_error import AttitudeError
from sitl_plant.camera import PinholeCamera
from sitl_plant.render import Renderer


def _angles(err: AttitudeError, steps: int) -> np.ndarray:
    out = np.empty((steps, 3))
    for k in range(steps):
        err.advance()
        out[k] = err.angles_rad
    return out


def test_attitude_noise_is_gauss_markov_of_the_given_size_and_time():
    err = AttitudeError((0.0, 0.0, 0.0), 0.2, 0.5, 0.001, seed=3)
    a = _angles(err, 400_000)  # 800 correlation times
    assert a.std(axis=0) == pytest.approx([math.radians(0.2)] * 3, rel=0.1)
    lag = 500  # one correlation time: e^-1
    r = (a[:-lag] * a[lag:]).mean(axis=0) / a.var(axis=0)
    assert r == pytest.approx([math.exp(-1.0)] * 3, abs=0.06)
    again = _angles(AttitudeError((0.0, 0.0, 0.0), 0.2, 0.5, 0.001, seed=3), 1000)
    assert np.array_equal(again, a[:1000])


def test_the_reported_attitude_is_the_truth_turned_by_bias_then_noise():
    err = AttitudeError((0.0, 0.3, 0.0), 0.1, 2.0, 0.001, seed=1)
    truth = quat_from_euler(0.1, -0.2, 0.7)
    expected = quat_multiply(quat_multiply(truth, quat_from_euler(0.0, math.radians(0.3), 0.0)), quat_from_euler(*err.angles_rad))
    assert np.allclose(err.reported(truth), expected)
    assert np.array_equal(AttitudeError((0.0, 0.0, 0.0), 0.0, 1.0, 0.001).reported(truth), truth)


def test_a_mounting_error_shifts_the_image_by_its_angle():
    centre = np.array([[0.0, 0.0, 0.0]])
    above = np.array([0.0, 0.0, 5.0]), np.array([1.0, 0.0, 0.0, 0.0])
    for pitch, roll in ((1.0, 0.0), (0.0, -0.5)):
        cam = PinholeCamera(mount_error_deg=(roll, pitch, 0.0))
        x, y = cam.normalized(centre, *above)[0]
        # the point straight below seen through a camera turned by the error: tan of the angle off axis
        assert x == pytest.approx(math.tan(math.radians(pitch)), abs=1e-12)
        assert y == pytest.approx(math.tan(math.radians(roll)), abs=1e-12)
    turned = PinholeCamera(mount_error_deg=(0.0, 0.0, 3.0)).camera_from_body
    assert np.allclose(turned @ quat_to_matrix(quat_from_euler(0, 0, math.radians(3.0))), PinholeCamera().camera_from_body)


def test_the_rendered_frame_carries_the_mounting_error():
    landmarks = np.array([[0.0, 0.0, 0.0]])
    pose = np.array([0.0, 0.0, 2.0]), np.array([1.0, 0.0, 0.0, 0.0])
    cam = PinholeCamera(mount_error_deg=(0.0, 2.0, 0.0))
    image = Renderer(cam, landmarks).render(*pose).astype(float)
    bright = image > 200
    v, u = np.nonzero(bright)
    w = image[bright]
    u_px = float((u * w).sum() / w.sum())
    assert u_px == pytest.approx(cam.to_pixels(cam.normalized(landmarks, *pose))[0, 0], abs=0.2)
    assert u_px - cam.cx_px == pytest.approx(cam.fx_px * math.tan(math.radians(2.0)), abs=0.2)
