"""The report's analysis of Case 3's limit cycle: its frequency measure against an analytic wave,
and the claim itself on short runs in the paper's conditions (the vibration sits at the virtual
spring's own frequency, and images every 1 ms do not remove it while a slower torque loop grows it)."""

from types import SimpleNamespace

import numpy as np
import pytest

from ibvs_sitl.paper_studies import _case, _with, dominant_hz, spring_hz, torque_pp_between
from ibvs_sitl.closed_loop import simulate


def test_dominant_frequency_of_a_recorded_torque_is_the_waves():
    t = np.arange(0.0, 30.0, 0.001)
    torque = np.zeros((len(t), 3))
    torque[:, 0] = 0.04 * np.sin(2 * np.pi * 45.0 * t) + 0.01 * np.sin(2 * np.pi * 3.0 * t) + 0.2
    assert dominant_hz(SimpleNamespace(time_s=t, torque_nm=torque)) == pytest.approx(45.0, abs=0.1)


def test_spring_frequency_is_sqrt_k_over_i():
    case = _case("case3")
    assert spring_hz(case) == pytest.approx(np.sqrt(100.0 / 1.2e-3) / (2 * np.pi))


@pytest.mark.simulation
def test_case3s_vibration_is_the_springs_and_the_torque_loop_not_the_images_sets_it():
    def vibration(**changes):
        run = simulate(_with(_case("case3"), duration_s=14.0, record_every=1, **changes), paper_conditions=True)
        end = run.time_s[-1]
        return torque_pp_between(run, end - 4.0, end), dominant_hz(run, after_s=end - 4.0)

    as_is, fast_images, slow_torque = vibration(), vibration(image_period_s=0.001), vibration(control_period_s=0.002)
    assert as_is[1] == pytest.approx(spring_hz(_case("case3")), rel=0.1)
    assert fast_images[0] > 0.8 * as_is[0]  # 1 ms images leave it
    assert slow_torque[0] > 1.6 * as_is[0]  # a torque held 2 ms grows it
