"""The eq. 56 controller: equilibrium, gravity compensation, torque signs, passivity of its terms."""

import math

import numpy as np
import pytest

from companion.controller import VirtualSpringGains, feature_error, virtual_spring_control
from companion.jacobian import body_jacobian
from companion.moments import Moments, features_from_moments, interaction_from_moments
from ibvs_common.frames import gravity_direction, quat_from_euler, skew

GAINS = VirtualSpringGains(mass_kg=0.9, k_v=(1.0, 1.0), k_spring=(100.0, 100.0, 100.0), gamma=1.5)
M_G = 0.9 * 9.81


def _view(case, position, yaw=0.0, roll=0.0, pitch=0.0):
    """Features, Jacobian and gravity direction as the companion would see them."""
    desired = case.desired_features()
    q = quat_from_euler(roll, pitch, yaw)
    pts = case.camera.normalized(case.landmarks.array, np.array(position, dtype=float), q)
    m = Moments.from_points(pts)
    s = features_from_moments(m, desired.z_star_m, desired.a_star)
    P = body_jacobian(interaction_from_moments(m, desired.z_star_m, desired.a_star))
    return s, P, desired.s_star, gravity_direction(q)


def test_hover_equilibrium_gives_weight_and_zero_torque(case1):
    s, P, s_star, y = _view(case1, case1.goal.position_m)
    out = virtual_spring_control(s, P, s_star, y, np.zeros(3), GAINS)
    assert out.thrust_n == pytest.approx(M_G, abs=1e-12)
    np.testing.assert_allclose(out.torque_nm, 0.0, atol=1e-12)


@pytest.mark.parametrize("roll, pitch", [(0.2, 0.0), (0.0, -0.3), (0.15, 0.25)])
def test_thrust_compensates_tilt(roll, pitch):
    y = gravity_direction(quat_from_euler(roll, pitch, 0.3))
    P = np.zeros((4, 6))
    out = virtual_spring_control(np.zeros(4), P, np.zeros(4), y, np.zeros(3), GAINS)
    assert out.thrust_n == pytest.approx(M_G / (math.cos(roll) * math.cos(pitch)), rel=1e-12)


def _torque_at(case1, dx=0.0, dy=0.0, dz=0.0, yaw=0.0):
    goal = np.array(case1.goal.position_m)
    s, P, s_star, y = _view(case1, goal + (dx, dy, dz), yaw=yaw)
    return virtual_spring_control(s, P, s_star, y, np.zeros(3), GAINS)


def test_displaced_forward_pitches_thrust_back(case1):
    # +x displacement: the thrust must tilt toward -x, i.e. a negative torque about body y (left).
    assert _torque_at(case1, dx=0.05).torque_nm[1] < 0
    assert _torque_at(case1, dx=-0.05).torque_nm[1] > 0


def test_displaced_left_rolls_thrust_right(case1):
    # +y displacement: thrust toward -y, a positive torque about body x (forward).
    assert _torque_at(case1, dy=0.05).torque_nm[0] > 0
    assert _torque_at(case1, dy=-0.05).torque_nm[0] < 0


def test_too_high_reduces_thrust_too_low_increases_it(case1):
    assert _torque_at(case1, dz=0.1).thrust_n == pytest.approx(M_G - 0.1, abs=1e-9)
    assert _torque_at(case1, dz=-0.1).thrust_n == pytest.approx(M_G + 0.1, abs=1e-9)


def test_yawed_left_gets_a_restoring_yaw_torque(case1):
    assert _torque_at(case1, yaw=0.1).torque_nm[2] == pytest.approx(-0.1, abs=2e-3)
    assert _torque_at(case1, yaw=-0.1).torque_nm[2] == pytest.approx(0.1, abs=2e-3)


def test_lateral_term_at_level_is_weight_times_feature_error():
    # Level, at the centre of mass: -H_h^T ds_h = m g (dy_n, dx_n, 0).
    P = np.zeros((4, 6))
    P[0:2, 0:3] = [[-1, 0, 0], [0, 1, 0]]
    s = np.array([0.03, -0.02, 0.0, 0.0])
    gains = VirtualSpringGains(mass_kg=0.9, k_spring=(0, 0, 0), gamma=0.0)
    out = virtual_spring_control(s, P, np.zeros(4), np.array([0, 0, -1.0]), np.zeros(3), gains)
    np.testing.assert_allclose(out.torque_nm, M_G * np.array([-0.02, 0.03, 0.0]), atol=1e-12)


def test_spring_torque_is_the_negative_gradient_of_its_potential():
    # u3 = [y]x K (y - e_g) is passive: omega . u3 = -dV3/dt with dy/dt = y x omega.
    rng = np.random.default_rng(3)
    K = np.diag([80.0, 100.0, 120.0])
    gains = VirtualSpringGains(mass_kg=0.9, k_v=(0, 0), k_spring=(80.0, 100.0, 120.0), gamma=0.0)
    e_g = np.array([0.0, 0.0, -1.0])

    def potential(y):
        return 0.5 * (y - e_g) @ K @ (y - e_g)

    for _ in range(50):
        y = gravity_direction(quat_from_euler(*rng.uniform(-0.6, 0.6, 3)))
        w = rng.normal(size=3)
        out = virtual_spring_control(np.zeros(4), np.zeros((4, 6)), np.zeros(4), y, np.zeros(3), gains)
        spring = out.torque_nm
        h = 1e-6
        dv_dt = (potential(y + h * skew(y) @ w) - potential(y - h * skew(y) @ w)) / (2 * h)
        assert w @ spring == pytest.approx(-dv_dt, rel=1e-6, abs=1e-9)


def test_vertical_and_yaw_terms_are_transpose_jacobian(case1):
    # u1 = -P_sv^T K_v ds_v: its power against any body twist equals -dV1/dt.
    s, P, s_star, y = _view(case1, np.array(case1.goal.position_m) + (0.05, -0.03, 0.4), yaw=0.2)
    gains = VirtualSpringGains(mass_kg=0.9, k_v=(1.3, 0.7), k_spring=(0, 0, 0), gamma=0.0)
    out = virtual_spring_control(s, P, s_star, y, np.zeros(3), gains)
    kv_ds = np.array([1.3, 0.7]) * feature_error(s, s_star)[2:4]
    rng = np.random.default_rng(5)
    for _ in range(20):
        w = rng.normal(size=3)
        dv1_dt = kv_ds @ (P[2:4, 3:6] @ w)
        lateral = -(M_G * (P[0:2, 0:3] * [1, 1, 2]) @ skew(y)).T @ feature_error(s, s_star)[0:2]
        assert w @ (out.torque_nm - lateral) == pytest.approx(-dv1_dt, rel=1e-9)


def test_damping_opposes_rate():
    gains = VirtualSpringGains(mass_kg=0.9, k_spring=(0, 0, 0), gamma=1.5)
    w = np.array([0.2, -0.4, 1.0])
    out = virtual_spring_control(np.zeros(4), np.zeros((4, 6)), np.zeros(4), np.array([0, 0, -1.0]), w, gains)
    np.testing.assert_allclose(out.torque_nm, -1.5 * w)


def test_gains_are_validated():
    with pytest.raises(ValueError, match="mass_kg"):
        VirtualSpringGains(mass_kg=0.0)
    with pytest.raises(ValueError, match="finite and in 0-"):
        VirtualSpringGains(mass_kg=1.0, gamma=-1.0)
    with pytest.raises(ValueError, match="finite and in 0-"):
        VirtualSpringGains(mass_kg=1.0, k_spring=(1e308, 1e308, 1e308))
