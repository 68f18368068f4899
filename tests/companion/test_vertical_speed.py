"""The hold's vertical-speed estimate (frames' height rate + accelerometer) and its braking thrust."""

import math

import numpy as np
import pytest

from companion.vertical_speed import VerticalSpeed, hold_thrust_n

G = 9.81
LEVEL = np.array([0.0, 0.0, -1.0])  # gravity direction, body FLU, level


def test_a_steady_descent_seen_in_the_frames_is_its_speed():
    est = VerticalSpeed(G)
    for k in range(90):  # 30 Hz frames of a descent at 0.8 m/s from 5 m: the alpha-beta filter converges on a ramp
        est.on_height(5.0 - 0.8 * k / 30, k / 30)
    assert est.up_m_s == pytest.approx(-0.8, abs=1e-6)


def test_one_frame_gives_no_estimate_and_a_gap_starts_again():
    est = VerticalSpeed(G)
    est.on_height(2.0, 0.0)
    assert est.up_m_s is None
    est.on_height(1.9, 0.1)
    assert est.up_m_s is not None
    before = est.up_m_s
    est.on_height(1.0, 5.0)  # after a stall: a new start, the speed kept until the next frame
    assert est.up_m_s == before


@pytest.mark.parametrize("tilt", [0.0, 0.4])
def test_the_accelerometer_propagates_the_speed_in_the_world_frame(tilt):
    est = VerticalSpeed(G)
    est.on_height(3.0, 0.0)
    est.on_height(3.0, 1 / 30)  # at rest
    y = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])  # gravity direction in body FLU, pitched by tilt
    # climbing at 0.5 m/s^2: the specific force R^T (a + g) e_z is -(g + 0.5) y in the body
    f = -(G + 0.5) * y
    for _ in range(1000):
        est.on_imu(f, y, 0.001)
    assert est.up_m_s == pytest.approx(0.5, abs=1e-9)


def test_non_finite_inputs_leave_the_estimate_alone():
    est = VerticalSpeed(G)
    est.on_height(3.0, 0.0)
    est.on_height(2.9, 0.1)
    v = est.up_m_s
    est.on_height(math.nan, 0.2)
    est.on_imu(np.array([math.inf, 0.0, 0.0]), LEVEL, 0.001)
    assert est.up_m_s == v


def test_hold_thrust_brakes_a_descent_and_is_bounded():
    w = 1.0 * G / math.cos(0.2)  # 1 kg tilted by 0.2 rad
    level = 1.0 * G
    assert hold_thrust_n(w, None, 2.0, G) == w
    assert hold_thrust_n(w, -1.0, 2.0, G) == pytest.approx(w + 2.0 / math.cos(0.2))
    assert hold_thrust_n(level, -10.0, 2.0, G) == pytest.approx(level + 0.5 * G)  # half a g at most
    assert hold_thrust_n(level, 10.0, 2.0, G) == pytest.approx(level - 0.5 * G)
    assert hold_thrust_n(level, -1.0, 0.0, G) == level  # damping 0: the plain hold
