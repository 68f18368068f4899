"""Why the level mode loses its landmarks through real ArduCopter while the paper's mode flies:
in process, with the plant's rate loop set to what ArduCopter's applies with the shipped
parameters (0.055 N m per rad/s in roll and pitch), and the companion's torque-to-rate gain at
eq. 56's gamma (1.5), as a real ArduCopter run has it. 3.7 % of the law's torque then reaches the
vehicle. The paper's mode converges on that share; the level mode's lateral loop does not (its
tilt per metre of error grows as the share shrinks), and it lands, as it did through real
ArduCopter. The plant's emulated ArduCopter, at its default gain of 1.5, flies both."""

import dataclasses as dc

import pytest

from ibvs_sitl.ardupilot_sitl import ARDUCOPTER_RATE_LOOP_NM_S, companion_for_ardupilot
from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.shipped import resolve_case

pytestmark = pytest.mark.simulation  # whole in-process runs, seconds each


def _on_arducopters_rate_loop(name: str) -> dict:
    """``name`` flown in process with the plant's rate loop at ArduCopter's gain and the
    companion's rate mapping of a real ArduCopter run (``companion_for_ardupilot``)."""
    case = load_case(resolve_case(name))
    plant = plant_config_for(case)
    plant = dc.replace(plant, flight_controller=dc.replace(plant.flight_controller, rate_gain_nm_s=ARDUCOPTER_RATE_LOOP_NM_S))
    companion = companion_config_for(case)
    gain = companion_for_ardupilot(companion, fc_port=14550).output.rate_gain_nm_s
    companion = dc.replace(companion, output=dc.replace(companion.output, rate_gain_nm_s=gain))
    run = simulate(case, companion=companion, plant=plant)
    return summarize(run, name, 1.0, "in-process", case.controller_mode, case.timing.setpoint_rate_hz)


def test_the_papers_mode_converges_on_the_share_of_its_torque_arducopter_flies():
    summary = _on_arducopters_rate_loop("case1")
    assert summary["converged"] and summary["final_position_error_m"] < 0.02, summary


def test_the_level_mode_loses_the_landmarks_on_that_share():
    summary = _on_arducopters_rate_loop("case1-level")
    assert not summary["converged"] and summary["final_position_error_m"] > 1.0, summary
