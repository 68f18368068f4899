"""FLU/ENU <-> FRD/NED conversions against rotation matrices and known attitudes."""

import math

import numpy as np
import pytest

from ibvs_common.frames import (enu_to_ned, euler_ned_frd, flu_to_frd, frd_to_flu, ned_to_enu,
                                      quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu)
from ibvs_common.frames import quat_from_euler, quat_multiply, quat_to_matrix

T_NED_ENU = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]])
F_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def test_vectors_map_and_invert():
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(flu_to_frd(v), [1, -2, -3])
    np.testing.assert_array_equal(enu_to_ned(v), [2, 1, -3])
    np.testing.assert_array_equal(frd_to_flu(flu_to_frd(v)), v)
    np.testing.assert_array_equal(ned_to_enu(enu_to_ned(v)), v)


def test_quaternion_conversion_matches_matrices():
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = quat_from_euler(*rng.uniform(-math.pi, math.pi, 3))
        q_ned = quat_enu_flu_to_ned_frd(q)
        np.testing.assert_allclose(quat_to_matrix(q_ned), T_NED_ENU @ quat_to_matrix(q) @ F_FRD_FLU, atol=1e-12)
        back = quat_ned_frd_to_enu_flu(q_ned)
        assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-12


def test_quaternion_conversion_is_the_two_half_turns_multiplied_out():
    s = 1 / math.sqrt(2)
    ned_enu, flu_frd = np.array([0.0, s, s, 0.0]), np.array([0.0, 1.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        want = quat_multiply(ned_enu, quat_multiply(q, flu_frd))
        want = -want if want[0] < 0 else want
        got = quat_enu_flu_to_ned_frd(q)
        np.testing.assert_allclose(got, want, atol=1e-15)
        assert got[0] >= 0
        np.testing.assert_array_equal(quat_enu_flu_to_ned_frd(tuple(q.tolist())), got)


@pytest.mark.parametrize("roll, pitch, yaw", [(0.1, 0.0, 0.0), (0.0, -0.2, 0.0), (0.0, 0.0, 0.4), (0.1, -0.2, 0.4)])
def test_euler_angles_keep_roll_flip_pitch_and_turn_heading(roll, pitch, yaw):
    r, p, y = euler_ned_frd(quat_enu_flu_to_ned_frd(quat_from_euler(roll, pitch, yaw)))
    assert r == pytest.approx(roll) and p == pytest.approx(-pitch)
    assert y == pytest.approx(math.pi / 2 - yaw)
