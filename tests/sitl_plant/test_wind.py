"""Wind: the Dryden filters' exact discretization against the analytic correlation functions, the
seeded gusts, and the drag acting on the air-relative velocity."""

import math

import numpy as np
import pytest

from sitl_plant.rigid_body import RigidBodyParams, RigidBodyState, step
from sitl_plant.wind import Wind, WindSettings, _expm, discretize, dryden_state_space


def _stationary_covariance(phi, L):
    """P = phi P phi^T + L L^T, solved exactly (Kronecker form)."""
    n = len(phi)
    return np.linalg.solve(np.eye(n * n) - np.kron(phi, phi), (L @ L.T).reshape(-1)).reshape(n, n)


def _variance_and_correlations(sigma, length, speed, longitudinal, dt_s, lags_s):
    """The discretized filter's stationary gust variance and its correlation at ``lags_s``."""
    A, B, C = dryden_state_space(sigma, length, speed, longitudinal)
    phi, L = discretize(A, B, dt_s)
    P = _stationary_covariance(phi, L)
    variance = (C @ P @ C.T).item()
    return variance, [(C @ np.linalg.matrix_power(phi, round(lag / dt_s)) @ P @ C.T).item() / variance for lag in lags_s]


# Dryden's correlation functions of the distance xi = V t: R_u = sigma^2 e^{-xi/L},
# R_v = R_w = sigma^2 (1 - xi / (2 L)) e^{-xi/L}
@pytest.mark.parametrize("longitudinal, sigma, length, dt_s", [(True, 0.45, 60.0, 0.001), (True, 0.45, 60.0, 0.01),
                                                                 (True, 0.45, 60.0, 0.1), (False, 0.3, 30.0, 0.001),
                                                                 (False, 0.3, 30.0, 0.01)])
def test_the_filters_have_drydens_variance_and_correlation_at_any_step(longitudinal, sigma, length, dt_s):
    speed, lags = 3.0, (1.0, 10.0, 30.0)
    variance, r = _variance_and_correlations(sigma, length, speed, longitudinal, dt_s, lags)
    assert variance == pytest.approx(sigma**2, rel=1e-6)
    for lag_s, measured in zip(lags, r):
        xi = speed * lag_s
        expected = math.exp(-xi / length) * (1.0 if longitudinal else 1 - xi / (2 * length))
        assert measured == pytest.approx(expected, rel=1e-5, abs=1e-9)


def test_the_matrix_exponential_of_a_rotation_generator():
    t = 2.7
    assert np.allclose(_expm(np.array([[0.0, -t], [t, 0.0]])), [[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]], atol=1e-12)


def test_gusts_are_seeded_along_the_mean_wind_and_of_the_given_size():
    settings = WindSettings(mean_m_s=(0.0, 3.0, 0.0), sigma_m_s=(0.5, 0.3, 0.2), length_m=(30.0, 15.0, 5.0))
    first = np.array([Wind(settings, 0.001, seed=4).advance() for _ in range(3)])
    a, b, c = Wind(settings, 0.001, seed=4), Wind(settings, 0.001, seed=4), Wind(settings, 0.001, seed=5)
    seq_a = np.array([a.advance() for _ in range(200000)])
    seq_b = np.array([b.advance() for _ in range(200000)])
    seq_c = np.array([c.advance() for _ in range(200000)])
    assert np.array_equal(seq_a, seq_b) and not np.array_equal(seq_a, seq_c)
    assert first.shape == (3, 3)
    gust = seq_a - (0.0, 3.0, 0.0)
    # u along the mean wind (world y), v across it (world -x), w up; 200 s hold ~10-40 correlation lengths
    std = gust.std(axis=0)
    assert std[1] == pytest.approx(0.5, rel=0.35) and std[0] == pytest.approx(0.3, rel=0.35) and std[2] == pytest.approx(0.2, rel=0.35)


def test_no_turbulence_is_the_constant_wind_and_turbulence_needs_a_mean_wind():
    wind = Wind(WindSettings(mean_m_s=(2.0, -1.0, 0.0)), 0.001)
    assert all(wind.advance() == (2.0, -1.0, 0.0) for _ in range(10))
    with pytest.raises(ValueError, match="mean wind"):
        WindSettings(sigma_m_s=(0.5, 0.5, 0.5))


def test_drag_acts_on_the_air_relative_velocity():
    params = RigidBodyParams(d1_kg_m=0.05)
    hover = params.mass_kg * params.gravity_m_s2
    state = RigidBodyState.at_rest((0.0, 0.0, 5.0))
    wind = (3.0, 0.0, 0.0)
    after = step(state, params, hover, np.zeros(3), 0.001, wind)
    # from rest in a 3 m/s wind: a = d1 |w| w / m (implicit Euler: to 1e-4)
    assert after.velocity_m_s[0] / 0.001 == pytest.approx(0.05 * 9.0 / params.mass_kg, rel=1e-3)
    for _ in range(20000):  # a level vehicle is carried along: (w - v)' = -(d1/m) (w - v)^2
        state = step(state, params, hover, np.zeros(3), 0.001, wind)
    analytic = 3.0 - 1.0 / (1.0 / 3.0 + params.d1_kg_m / params.mass_kg * 20.0)
    assert state.velocity_m_s[0] == pytest.approx(analytic, rel=1e-3)
    assert np.allclose(state.velocity_m_s[1:], 0.0)
    still = step(RigidBodyState.at_rest((0.0, 0.0, 5.0)), params, hover, np.zeros(3), 0.001)
    assert np.allclose(still.velocity_m_s, 0.0, atol=1e-12)
