"""The level mode where the paper's ideal vehicle is not: an attitude-estimate bias, wind with
turbulence, a far start on limited rotors, image noise. In process (the same cores as the two
processes); each case file is shipped (configs/cases/), the paper's mode beside where it matters."""

import numpy as np
import pytest

from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import convergence_time, residual_p2p
from ibvs_sitl.shipped import resolve_case

pytestmark = pytest.mark.simulation


def _fly(name):
    case = load_case(resolve_case(name))
    return case, simulate(case)


@pytest.fixture(scope="module")
def nominal():
    return _fly("case1-level")


def test_the_nominal_level_case_still_converges_without_a_residual(nominal):
    _, run = nominal
    t = convergence_time(run)
    print(f"case1-level: converged at {t} s, residual {residual_p2p(run) * 100:.3f} cm")
    assert t is not None and t <= 15.0  # measured 5.2 s
    assert residual_p2p(run) <= 0.01


def test_integral_action_removes_the_offset_of_a_03_deg_attitude_bias():
    _, level = _fly("case1-bias-level")
    _, paper = _fly("case1-bias")
    late = level.time_s >= level.time_s[-1] - 5.0
    offset = np.abs(level.position_m[late] - level.goal_position_m).mean(axis=0)
    print(f"0.3 deg bias: level final {level.position_error_m[-1] * 100:.2f} cm (paper {paper.position_error_m[-1] * 100:.2f} cm), "
          f"level offset {np.round(offset * 100, 2)} cm")
    assert level.position_error_m[-1] <= 0.01 and residual_p2p(level) <= 0.01  # measured 0.30 cm, 0.13 cm
    assert paper.position_error_m[-1] > 0.04  # the paper's law: a steady offset (measured 5.6 cm)


def test_wind_and_turbulence_are_held_to_within_3_cm():
    _, run = _fly("case1-wind-level")
    after = run.time_s >= 20.0
    print(f"3 m/s + turbulence: final {run.position_error_m[-1] * 100:.2f} cm, worst after 20 s "
          f"{run.position_error_m[after].max() * 100:.2f} cm, converged at {convergence_time(run)} s")
    assert run.position_error_m[-1] <= 0.03  # measured 0.84 cm
    assert run.position_error_m[after].max() <= 0.05  # converged (<= 5 cm) by 20 s; measured 3.1 cm


def test_a_far_start_on_limited_rotors_converges_within_the_tilt_limit():
    case, run = _fly("case-far-level")
    print(f"20 m up, 5 m off, 0-6 N rotors: converged at {convergence_time(run)} s, max tilt {run.tilt_rad.max():.4f} rad, "
          f"saturated {run.saturated.mean() * 100:.1f} % of steps, {run.frames_dropped} frames without every landmark")
    assert convergence_time(run) is not None
    assert run.tilt_rad.max() <= case.level.max_tilt_rad + 1e-3
    assert run.saturated.mean() <= 0.08  # measured 6.1 % (4.0 % with setpoints at 1 kHz)
    assert run.frames_dropped == 0


def test_image_noise_neither_inflates_the_thrust_peak_nor_slows_convergence(nominal):
    _, clean = nominal
    _, noisy = _fly("case6-level")
    t_clean, t_noisy = convergence_time(clean), convergence_time(noisy)
    ratio = noisy.thrust_n.max() / clean.thrust_n.max()
    print(f"2 px noise: thrust peak {noisy.thrust_n.max():.2f} N vs {clean.thrust_n.max():.2f} N ({ratio:.2f}x), "
          f"convergence {t_noisy} s vs {t_clean} s")
    assert ratio <= 1.5  # measured 1.32x (2.5x with the faster rate filter and no bounds)
    # measured 6.1 s against 5.2 s (5.2-6.3 s over seeds 1-3)
    assert t_noisy is not None and abs(t_noisy - t_clean) <= 0.2 * t_clean
