"""Image-moment features and their interaction matrix: reference values and finite differences."""

import math

import numpy as np
import pytest

from companion.moments import DegeneratePointSet, point_features, point_interaction_matrix, wrap_alpha

REF_POINTS = np.array([[0.10, 0.07], [-0.05, 0.11], [-0.12, -0.04], [0.08, -0.09]])


def test_reference_vector_of_the_design_note():
    s = point_features(REF_POINTS, 1.0, 0.2374)
    np.testing.assert_allclose(s, [0.005, 0.025, 2.0, -0.138691114], atol=1e-9)
    L = point_interaction_matrix(REF_POINTS, 1.0, 0.2374)
    np.testing.assert_allclose(L[3], [0, 0, 0, 5.4078601062e-02, 1.2707186510e-01, -1], atol=1e-11)


def _features_of_camera_points(cam_pts, z_star, a_star):
    return point_features(cam_pts[:, :2] / cam_pts[:, 2:3], z_star, a_star)


def _random_scene(rng):
    """Random asymmetric points on a plane parallel to the image plane, and a* making a_n = depth."""
    while True:
        n = int(rng.integers(3, 9))
        depth = rng.uniform(0.4, 8.0)
        centre = rng.uniform(-0.4, 0.4, 2)
        spread = rng.uniform(0.05, 0.4)
        xy = centre + spread * rng.normal(size=(n, 2))
        mu = xy - xy.mean(axis=0)
        mu20, mu02, mu11 = (mu[:, 0] ** 2).sum(), (mu[:, 1] ** 2).sum(), (mu[:, 0] * mu[:, 1]).sum()
        a = mu20 + mu02
        if (mu20 - mu02) ** 2 + 4 * mu11**2 > 1e-2 * a * a and mu20 * mu02 - mu11**2 > 1e-3 * a * a:
            break
    cam = np.column_stack([xy * depth, np.full(n, depth)])
    z_star = rng.uniform(0.3, 3.0)
    a_star = a * depth**2 / z_star**2
    return cam, z_star, a_star


def test_interaction_matrix_matches_finite_differences_of_camera_motion():
    rng = np.random.default_rng(2024)
    h = 1e-6
    worst = 0.0
    for _ in range(250):
        cam, z_star, a_star = _random_scene(rng)
        s0 = _features_of_camera_points(cam, z_star, a_star)
        assert s0[2] == pytest.approx(cam[0, 2], rel=1e-12), "a_n must equal the depth"
        L = point_interaction_matrix(cam[:, :2] / cam[:, 2:3], z_star, a_star)
        numeric = np.zeros((4, 6))
        for j in range(6):
            twist = np.zeros(6)
            twist[j] = 1.0
            v, w = twist[:3], twist[3:]
            rate = -v - np.cross(w, cam)  # a fixed point seen from a moving camera
            plus = _features_of_camera_points(cam + h * rate, z_star, a_star)
            minus = _features_of_camera_points(cam - h * rate, z_star, a_star)
            diff = plus - minus
            diff[3] = wrap_alpha(diff[3])
            numeric[:, j] = diff / (2 * h)
        worst = max(worst, float(np.abs(numeric - L).max()))
    assert worst <= 1e-5, worst


def test_features_do_not_depend_on_point_order():
    rng = np.random.default_rng(1)
    perm = rng.permutation(len(REF_POINTS))
    np.testing.assert_allclose(point_features(REF_POINTS[perm], 1.0, 0.2374), point_features(REF_POINTS, 1.0, 0.2374))


def test_a_n_is_depth_and_x_n_is_lateral_offset_for_a_parallel_plane():
    ground = np.array([[0.3, 0.1], [-0.1, 0.25], [-0.2, -0.1], [0.05, -0.3]])
    z_star = 0.5
    a_star = float(((ground / z_star - (ground / z_star).mean(0)) ** 2).sum())
    for depth, shift in [(0.5, (0, 0)), (2.0, (0.3, -0.2)), (5.5, (-0.5, 0.5))]:
        pts = (ground + shift) / depth
        s = point_features(pts, z_star, a_star)
        assert s[2] == pytest.approx(depth)
        np.testing.assert_allclose(s[:2], ground.mean(0) + shift, atol=1e-12)


@pytest.mark.parametrize(
    "points, message",
    [
        (np.array([[0.1, 0.2], [0.3, 0.1]]), "at least 3 points"),
        (np.array([[0.1, 0.2], [np.nan, 0.1], [0.0, 0.0]]), "NaN or inf"),
        (np.array([[0.1, 0.2], [np.inf, 0.1], [0.0, 0.0]]), "NaN or inf"),
        (np.array([[0.1, 0.1], [0.1, 0.1], [0.1, 0.1]]), "zero area"),
        (np.array([[0.0, 0.0], [0.1, 0.1], [0.2, 0.2], [0.3, 0.3]]), "zero area"),
        (np.array([[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1], [0.1, -0.1]]), "isotropic"),
        (np.zeros((4, 3)), "shape"),
    ],
)
def test_bad_point_sets_raise_a_clear_value_error(points, message):
    with pytest.raises(ValueError, match=message):
        point_features(points, 1.0, 0.2)
    with pytest.raises(DegeneratePointSet):
        point_interaction_matrix(points, 1.0, 0.2)


def test_alpha_wrap_is_modulo_pi_into_half_open_interval():
    assert wrap_alpha(math.pi) == pytest.approx(0.0)
    assert wrap_alpha(0.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_alpha(-0.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_alpha(0.75 * math.pi) == pytest.approx(-0.25 * math.pi)


def test_moments_in_plain_floats_equal_the_numpy_reductions():
    """from_points sums in plain floats (a handful of points); the numpy form is the reference."""
    from companion.moments import Moments

    rng = np.random.default_rng(3)
    for n in (3, 4, 5, 8, 17, 60):
        pts = rng.normal(0.0, 0.2, (n, 2))
        m = Moments.from_points(pts)
        d = pts - pts.mean(axis=0)
        dx, dy = d[:, 0], d[:, 1]
        reference = [*pts.mean(axis=0), (dx * dx).sum(), (dy * dy).sum(), (dx * dy).sum(),
                     (dx ** 3).sum(), (dy ** 3).sum(), (dx * dx * dy).sum(), (dx * dy * dy).sum()]
        got = [m.xg, m.yg, m.mu20, m.mu02, m.mu11, m.mu30, m.mu03, m.mu21, m.mu12]
        np.testing.assert_allclose(got, reference, rtol=1e-12, atol=1e-15)
        assert m.n == n
