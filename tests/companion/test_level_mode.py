"""The level mode: gravity-aligned features, the rate filter, and the predictions of docs/level-mode.md."""

import dataclasses
import math

import numpy as np
import pytest

from companion.level import FeatureRateFilter, LevelSettings, gravity_aligned_points, level_features, leveling_rotation
from companion.moments import point_features
from ibvs_common.frames import gravity_direction, quat_from_axis_angle, quat_from_euler, quat_multiply
from ibvs_sitl.case import Pose, load_case
from ibvs_sitl.closed_loop import simulate
from tests.conftest import CASES


def test_leveling_rotation_takes_gravity_down_and_keeps_heading():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = quat_from_euler(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3))
        y = gravity_direction(q)
        R = leveling_rotation(y)
        np.testing.assert_allclose(R @ y, [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(leveling_rotation(np.array([0, 0, -1.0])), np.eye(3))


def test_virtual_features_do_not_change_when_the_body_tilts(case1):
    pos = np.array([0.2, -0.1, 2.0])
    desired = case1.desired_features()
    level_view = None
    heading = quat_from_euler(0.0, 0.0, 0.4)
    # tilts about horizontal world axes keep the heading (the twist about the vertical)
    for axis_angle, tilt in [(0.0, 0.0), (0.3, 0.2), (2.0, 0.35), (-1.2, 0.15)]:
        q = quat_multiply(quat_from_axis_angle(np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0]), tilt), heading)
        pts = case1.camera.normalized(case1.landmarks.array, pos, q)
        s, _ = level_features(pts, gravity_direction(q), desired.z_star_m, desired.a_star)
        if level_view is None:
            level_view = s
        np.testing.assert_allclose(s, level_view, atol=1e-12)
        if tilt:
            assert np.abs(point_features(pts, desired.z_star_m, desired.a_star) - level_view).max() > 0.05
    assert level_view[2] == pytest.approx(2.0)  # a_n is the height


def test_gravity_aligned_points_of_a_level_camera_are_unchanged():
    pts = np.array([[0.1, 0.2], [-0.3, 0.05], [0.0, -0.1]])
    np.testing.assert_allclose(gravity_aligned_points(pts, np.array([0, 0, -1.0])), pts, atol=1e-15)


def test_rate_filter_recovers_a_constant_rate_from_noisy_frames():
    rng = np.random.default_rng(1)
    filt = FeatureRateFilter(0.5, 0.2)
    truth = np.array([0.3, -0.2, -0.5, 0.05])
    for k in range(200):
        t = k * 0.033
        rate = filt.update(truth * t + rng.normal(0, 1e-3, 4), t)
    np.testing.assert_allclose(rate, truth, atol=0.05)
    with pytest.raises(ValueError, match="alpha-beta"):
        LevelSettings(rate_alpha=0.5, rate_beta=3.5)


def _lateral_run(k, tau, d1=0.0, seconds=24.0, start=(0.05, 0.0, 0.5)):
    case = load_case(CASES / "case1-level.toml")
    return simulate(dataclasses.replace(
        case, vehicle=dataclasses.replace(case.vehicle, d1_kg_m=d1),
        controller=dataclasses.replace(case.controller, k_spring=(k, k, k)),
        # the spring-damper alone, as the analysis has it: no integral, no bounds
        level=dataclasses.replace(case.level, tau_lateral_s=tau, integral_lateral_1_s=0.0, integral_vertical_1_s=0.0,
                                  max_tilt_rad=0.0, max_vertical_error_m=0.0), start=Pose(start, 0.0),
        info=dataclasses.replace(case.info, duration_s=seconds)))


@pytest.mark.simulation
@pytest.mark.parametrize("k", [60.0, 100.0])
def test_undamped_lateral_period_matches_the_prediction(k):
    # docs/level-mode.md: w = g sqrt(m / k); tau = 0 and no drag leave an undamped oscillator
    run = _lateral_run(k, tau=0.0)
    x, t = run.position_m[:, 0], run.time_s
    ups = [t[i] for i in range(1, len(x)) if x[i - 1] < 0 <= x[i]]
    measured = float(np.diff(ups).mean())
    predicted = 2 * math.pi / (9.81 * math.sqrt(0.9 / k))
    assert measured == pytest.approx(predicted, rel=0.10)
    assert np.abs(x[t > t[-1] - 5]).max() > 0.03  # no decay without damping


@pytest.mark.simulation
def test_inside_the_damping_range_it_converges_without_drag_and_above_it_does_not():
    good = _lateral_run(20.0, tau=0.8, start=(0.5, 0.5, 2.0))
    assert good.position_error_m[good.time_s > 15].max() < 0.01
    bad = _lateral_run(20.0, tau=6.0, start=(0.5, 0.5, 2.0))  # above 1 / (w^2 D) ~ 3.3 s
    assert bad.diverged or bad.position_error_m[bad.time_s > 15].max() > 0.05


@pytest.mark.simulation
def test_case1_level_in_process_converges_without_a_limit_cycle():
    from ibvs_sitl.metrics import convergence_time, residual_p2p

    run = simulate(load_case(CASES / "case1-level.toml"))
    assert convergence_time(run) is not None and convergence_time(run) <= 15.0
    assert residual_p2p(run) <= 0.01


# ---- integral action and the bounded spring ------------------------------------------------------
def test_the_integral_integrates_near_the_goal_only_is_bounded_and_freezes_a_saturated_channel():
    from companion.level import ErrorIntegral

    settings = LevelSettings(enabled=True, integral_lateral_1_s=0.5, integral_vertical_1_s=0.25, integral_limit_m=0.1,
                             integral_zone_m=0.2)
    integral = ErrorIntegral(settings)
    error = np.array([0.02, -0.01, 0.04, 0.3])
    out = [integral.update(error, 0.1 * k, (False, False)) for k in range(11)]  # 1 s of 10 Hz frames
    assert np.allclose(out[-1], [0.5 * 0.02, 0.5 * -0.01, 0.25 * 0.04, 0.0])  # k_i * e * 1 s; alpha never
    for k in range(11, 200):  # 18 s more: the bound (limit_m, in metres of error) holds
        out = integral.update(error, 0.1 * k, (False, False))
    assert out[0] == pytest.approx(0.1) and out[2] == pytest.approx(0.1) and abs(out[1]) < 0.1
    frozen = integral.update(-error, 20.0, (True, True))
    assert np.allclose(frozen, out)  # a saturated spring's channel is not integrated (no wind-up)
    far = integral.update(np.array([0.3, 0.0, 0.5, 0.0]), 20.1, (False, False))
    assert np.allclose(far, out)  # outside the zone: the transient is the spring's job
    moving = integral.update(-error, 20.2, (False, False), rate=np.array([0.2, 0.0, 0.2, 0.0]))
    assert np.allclose(moving, out)  # still on its way in (faster than zone / 2 per second)
    assert np.allclose(integral.update(error, 25.0, (False, False)), 0.0)  # a 5 s gap between frames clears it
    integral.reset()
    assert integral.value == [0.0, 0.0, 0.0]


def test_the_bounded_spring_keeps_the_direction_and_caps_the_size():
    from companion.level import bounded_error, lateral_error_limit_m

    limit = lateral_error_limit_m(0.5, (20.0, 20.0, 20.0), 0.9, 9.81)
    assert limit == pytest.approx(20.0 * math.tan(0.5) / (0.9 * 9.81))  # k sin(tilt) = m g dx cos(tilt), eq. 56 at rest
    out, hit = bounded_error(np.array([3.0, -4.0, -7.0, 0.2]), limit, 2.0)
    assert hit == (True, True)
    assert math.hypot(out[0], out[1]) == pytest.approx(limit) and out[0] / out[1] == pytest.approx(-0.75)
    assert out[2] == pytest.approx(-0.25 * limit) and out[3] == 0.2  # far to the side: a quarter of it, descend slowly
    level, hit = bounded_error(np.array([0.3, 0.4, -7.0, 0.0]), limit, 2.0)
    assert hit == (False, True) and level[2] == -2.0
    small, hit = bounded_error(np.array([0.01, 0.02, 0.03, 0.0]), limit, 2.0)
    assert hit == (False, False) and np.array_equal(small, [0.01, 0.02, 0.03, 0.0])
    assert np.array_equal(bounded_error(np.array([9.0, 9.0, 9.0, 0.0]), 0.0, 0.0)[0], [9.0, 9.0, 9.0, 0.0])


def test_the_bounded_spring_asks_eq_56_for_no_more_than_the_tilt_limit():
    """Eq. 56 in the level view, at rest and level with a large lateral error bounded to the limit:
    the torque balance k sin(tilt) = m g dx cos(tilt) puts the equilibrium tilt at the limit."""
    from companion.controller import VirtualSpringGains, virtual_spring_control
    from companion.level import bounded_error, lateral_error_limit_m

    gains = VirtualSpringGains(mass_kg=0.9, k_spring=(20.0, 20.0, 20.0))
    limit = lateral_error_limit_m(0.5, gains.k_spring, gains.mass_kg, gains.gravity_m_s2)
    s_star = np.array([0.0, 0.0, 0.5, 0.0])
    P = np.zeros((4, 6))
    P[0, 0] = P[1, 1] = -1.0  # the level view: dx_n = -p_x (translation columns only matter here)
    error, _ = bounded_error(np.array([-5.0, 0.0, 0.0, 0.0]), limit, 0.0)
    tilts = np.linspace(-1.0, 1.0, 4001)
    torques = [virtual_spring_control(s_star + error, P, s_star, np.array([math.sin(t), 0.0, -math.cos(t)]),
                                      np.zeros(3), gains).torque_nm[1] for t in tilts]  # gravity in a pitched body
    crossings = tilts[1:][np.diff(np.asarray(torques) > 0)]
    assert len(crossings) == 1 and abs(crossings[0]) == pytest.approx(0.5, abs=0.01)


def test_gravity_aligned_points_equal_the_matrix_form():
    """The plain-float bearings against ``C R_t C^T`` applied with numpy, tilted up to 0.6 rad; a
    bearing above the virtual horizon is NaN."""
    from ibvs_common.frames import CAMERA_FROM_BODY

    rng = np.random.default_rng(5)
    for _ in range(30):
        y = gravity_direction(quat_from_euler(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3)))
        pts = rng.uniform(-0.8, 0.8, (6, 2))
        turn = CAMERA_FROM_BODY @ leveling_rotation(y) @ CAMERA_FROM_BODY.T
        virtual = np.column_stack([pts, np.ones(len(pts))]) @ turn.T
        np.testing.assert_allclose(gravity_aligned_points(pts, y), virtual[:, :2] / virtual[:, 2:3], rtol=1e-12, atol=1e-14)
    upside_down = gravity_aligned_points(np.array([[0.1, 0.2]]), np.array([0.0, 0.0, 1.0]))
    assert np.isnan(upside_down).all()


def test_level_jacobian_keeps_translation_and_turns_body_rates_into_heading_rate():
    """Rotation enters the virtual features only through the heading, which a body rate ``w`` turns
    at ``-y . w``: the plain-float columns against the numpy form, the heading column times ``-y``."""
    from companion.level import level_jacobian

    rng = np.random.default_rng(8)
    for _ in range(20):
        P, y = rng.normal(size=(4, 6)), gravity_direction(quat_from_euler(*rng.uniform(-0.5, 0.5, 3)))
        got = level_jacobian(P, y)
        np.testing.assert_array_equal(got[:, :3], P[:, :3])
        np.testing.assert_allclose(got[:, 3:], np.outer(P[:, 5], -y), rtol=1e-15, atol=1e-15)
