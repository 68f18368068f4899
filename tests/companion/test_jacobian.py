"""Body Jacobian P = L cS_r against finite differences of real body motion, with a camera offset."""

import numpy as np
import pytest

from companion.jacobian import body_jacobian, camera_twist_transform
from companion.moments import point_features, point_interaction_matrix, wrap_alpha
from ibvs_common.frames import skew

REF_POINTS = np.array([[0.10, 0.07], [-0.05, 0.11], [-0.12, -0.04], [0.08, -0.09]])
CAM_FROM_BODY = np.diag([1.0, -1.0, -1.0])


def test_reference_row_and_centre_of_mass_blocks():
    P = body_jacobian(point_interaction_matrix(REF_POINTS, 1.0, 0.2374))
    np.testing.assert_allclose(P[0], [-1, 0, 0, -4.8138163437e-04, 2.0166560657, -0.025], atol=1e-10)
    np.testing.assert_allclose(P[0:2, 0:3], [[-1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(P[2:4, 0:3], [[0, 0, 1], [0, 0, 0]])


def test_twist_transform_maps_body_twist_to_camera_twist():
    offset = np.array([0.1, -0.05, -0.03])
    v, w = np.array([0.3, -0.2, 0.1]), np.array([0.5, 0.4, -0.7])
    cam = camera_twist_transform(offset) @ np.concatenate([v, w])
    np.testing.assert_allclose(cam[:3], CAM_FROM_BODY @ (v + np.cross(w, offset)))
    np.testing.assert_allclose(cam[3:], CAM_FROM_BODY @ w)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.08, -0.04, -0.05), (-0.1, 0.1, 0.02)])
def test_body_jacobian_matches_finite_differences_of_body_motion(offset):
    rng = np.random.default_rng(7)
    offset = np.array(offset)
    h = 1e-6
    for _ in range(40):
        height = rng.uniform(0.5, 6.0)
        ground = rng.uniform(-0.6, 0.6, (5, 2))
        # landmarks in body FLU for a level body: z = -height
        body_pts = np.column_stack([ground, np.full(5, -height)])

        def features(pts_body):
            cam = (pts_body - offset) @ CAM_FROM_BODY.T
            return point_features(cam[:, :2] / cam[:, 2:3], z_star, a_star)

        cam0 = (body_pts - offset) @ CAM_FROM_BODY.T
        norm0 = cam0[:, :2] / cam0[:, 2:3]
        depth = cam0[0, 2]
        z_star = 1.0
        a_star = float(((norm0 - norm0.mean(0)) ** 2).sum()) * depth**2
        P = body_jacobian(point_interaction_matrix(norm0, z_star, a_star), offset)
        numeric = np.zeros((4, 6))
        for j in range(6):
            twist = np.zeros(6)
            twist[j] = 1.0
            rate = -twist[:3] - body_pts @ skew(twist[3:]).T  # -v - w x p, body FLU
            diff = features(body_pts + h * rate) - features(body_pts - h * rate)
            diff[3] = wrap_alpha(diff[3])
            numeric[:, j] = diff / (2 * h)
        np.testing.assert_allclose(numeric, P, atol=1e-5)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="shape"):
        body_jacobian(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="shape"):
        camera_twist_transform(np.zeros(2))
