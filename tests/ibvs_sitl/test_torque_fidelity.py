"""The applied-against-commanded torque fit of ``ibvs_sitl.torque_fidelity`` on signals of known ratio and lag."""

import numpy as np

from ibvs_sitl.torque_fidelity import fit_axes


def test_the_fit_recovers_each_axis_ratio_and_lag():
    rng = np.random.default_rng(1)
    truth_t = np.arange(0.0, 20.0, 0.001)  # the plant's 1 kHz steps
    command_t = truth_t[::4]  # setpoints at 250 Hz
    # a band-limited torque per axis (a few slow sines, random phases); the rotors apply it late and scaled
    freqs, phases = np.array([0.3, 1.1, 2.7, 5.3]), rng.uniform(0, 6, (3, 4))

    def torque(t, axis):
        return sum(np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, phases[axis]))

    commanded = np.stack([torque(command_t, i) for i in range(3)], axis=1)
    ratios, lags_ms = (0.9, 0.17, 0.07), (0, 8, 28)
    applied = np.stack([ratios[i] * torque(truth_t - lags_ms[i] * 1e-3, i) for i in range(3)], axis=1)
    applied += rng.normal(0.0, 0.002, applied.shape)
    fits = fit_axes(command_t, commanded, truth_t, applied)
    assert [f.axis for f in fits] == ["roll", "pitch", "yaw"]
    for fit, ratio, lag_ms in zip(fits, ratios, lags_ms):
        assert abs(fit.lag_s * 1e3 - lag_ms) <= 1.0, fits
        assert abs(fit.ratio - ratio) < 0.02 * ratio + 0.003, fits
        assert fit.correlation > 0.95, fits


def test_an_axis_never_commanded_reports_nan_not_a_crash():
    t = np.arange(0.0, 2.0, 0.001)
    commanded = np.zeros((len(t), 3))
    commanded[:, 0] = np.sin(t)
    fits = fit_axes(t, commanded, t, commanded.copy())
    assert abs(fits[0].ratio - 1.0) < 1e-9 and fits[0].lag_s == 0.0
    assert np.isnan(fits[1].ratio) and fits[1].samples == 0
