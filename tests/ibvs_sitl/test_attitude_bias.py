"""How much a real estimator's attitude bias costs: Case 1 in process with the attitude the flight
controller reports turned by 0.3 deg of pitch (``[sensing] attitude_bias_deg``), both control laws.
The paper's law has no integral action, so a constant bias is a constant offset; the level mode's
integral action takes it out but for what the bias does to the gravity-aligned view itself
(a_n * bias = 0.5 m * 5.2 mrad = 2.6 mm)."""

import dataclasses

import numpy as np
import pytest

from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.shipped import resolve_case

pytestmark = pytest.mark.simulation


def _offset(name: str, bias_deg) -> np.ndarray:
    case = load_case(resolve_case(name))
    case = dataclasses.replace(case, sensing=dataclasses.replace(case.sensing, attitude_bias_deg=bias_deg))
    run = simulate(case)
    late = run.time_s >= run.time_s[-1] - 5.0
    return (run.position_m[late] - run.goal_position_m).mean(axis=0)


@pytest.mark.parametrize("name, low_m, high_m", [("case1", 0.04, 0.09), ("case1-level", 0.001, 0.005)])
def test_a_03_deg_pitch_bias_becomes_a_steady_offset_along_x(name, low_m, high_m):
    offset = _offset(name, (0.0, 0.3, 0.0))
    print(f"{name}: 0.3 deg pitch bias -> mean offset over the last 5 s {offset.round(4)} m")
    assert low_m <= -offset[0] <= high_m  # measured: paper 0.062 m, level 0.0029 m (0.015 m without the integral)
    assert abs(offset[1]) < 0.005 and abs(offset[2]) < 0.005
