"""The level mode on ArduCopter, in process, with the plant's loops set to what ArduCopter's do
with the shipped parameters.

Body rates (``rate = gyro + tau / 1.5``) through ArduCopter's rate loop with
``configs/ardupilot/companion.parm`` (0.055 N m per rad/s in roll and pitch) deliver 3.7 % of
eq. 56's torque. The paper's mode converges on that share; the level mode does not (its tilt per
metre of error grows as the share shrinks) and lands, as it did through real ArduCopter. So in the
level mode the companion sends attitude targets (``attitude_from_spring``) and ArduCopter flies
them with the attitude and rate loops of ``configs/ardupilot/level.parm``: that converges."""

import dataclasses as dc

import pytest

from ibvs_sitl.ardupilot_sitl import ARDUCOPTER_RATE_LOOP_NM_S, ARDUPILOT_LEVEL_PARM, ARDUPILOT_PARM, companion_for_ardupilot
from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize
from ibvs_sitl.run_configs import companion_config_for, plant_config_for
from ibvs_sitl.shipped import resolve_case

pytestmark = pytest.mark.simulation  # whole in-process runs, seconds each


def _parm(path) -> dict[str, float]:
    lines = (line.split("#")[0].split() for line in path.read_text().splitlines())
    return {words[0]: float(words[1]) for words in lines if len(words) == 2}


def _on_arducopter(name: str, level_parm: bool, attitude_targets: bool | None = None) -> dict:
    """``name`` flown in process with the companion's output of a real ArduCopter run
    (``companion_for_ardupilot``; ``attitude_targets`` overrides its choice) and the plant's rate
    loop (and, with ``level_parm``, its attitude loop) at what ArduCopter's give with the shipped
    parameters: rate gains scale with ``ATC_RAT_*_P`` from the measured
    :data:`ARDUCOPTER_RATE_LOOP_NM_S`."""
    case = load_case(resolve_case(name))
    base, level = _parm(ARDUPILOT_PARM), _parm(ARDUPILOT_LEVEL_PARM)
    fc = {"rate_gain_nm_s": ARDUCOPTER_RATE_LOOP_NM_S}
    if level_parm:
        scale = level["ATC_RAT_RLL_P"] / base["ATC_RAT_RLL_P"]
        fc = {"rate_gain_nm_s": (scale * ARDUCOPTER_RATE_LOOP_NM_S[0], scale * ARDUCOPTER_RATE_LOOP_NM_S[1], ARDUCOPTER_RATE_LOOP_NM_S[2]),
              "attitude_gain_1_s": (level["ATC_ANG_RLL_P"], level["ATC_ANG_PIT_P"], 4.5)}
    plant = plant_config_for(case)
    plant = dc.replace(plant, flight_controller=dc.replace(plant.flight_controller, **fc))
    companion = companion_config_for(case)
    output = companion_for_ardupilot(companion, fc_port=14550).output
    if attitude_targets is not None:
        output = dc.replace(output, attitude_from_spring=attitude_targets)
    companion = dc.replace(companion, output=output)
    run = simulate(case, companion=companion, plant=plant)
    return summarize(run, name, 1.0, "in-process", case.controller_mode, case.timing.setpoint_rate_hz)


def test_the_papers_mode_converges_on_the_share_of_its_torque_arducopters_rate_loop_flies():
    assert not companion_for_ardupilot(companion_config_for(load_case(resolve_case("case1"))), 14550).output.attitude_from_spring
    summary = _on_arducopter("case1", level_parm=False)
    assert summary["converged"] and summary["final_position_error_m"] < 0.02, summary


def test_the_level_mode_on_body_rates_loses_the_landmarks_on_that_share():
    summary = _on_arducopter("case1-level", level_parm=False, attitude_targets=False)
    assert not summary["converged"] and summary["final_position_error_m"] > 1.0, summary


def test_the_level_mode_converges_on_attitude_targets_through_level_parms_loops():
    summary = _on_arducopter("case1-level", level_parm=True)
    assert summary["converged"] and summary["convergence_time_s"] < 20.0, summary
    assert summary["final_position_error_m"] < 0.005
