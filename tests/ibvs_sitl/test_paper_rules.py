"""The reproduction report's rules, each on short runs in the paper's conditions: each passes on
the case it judges and fails on a run that does not show the claim."""

import dataclasses as dc

import pytest

from ibvs_sitl.batch import judge
from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize
from tests.conftest import CASES

pytestmark = pytest.mark.simulation


def _short(name, seconds, noise_px=None):
    case = load_case(CASES / f"{name}.toml")
    case = dc.replace(case, info=dc.replace(case.info, duration_s=seconds))
    if noise_px is not None:
        case = dc.replace(case, sensing=dc.replace(case.sensing, noise_px=noise_px))
    run = simulate(case, paper_conditions=True)
    return summarize(run, name, 1.0), {f.name: getattr(run, f.name) for f in dc.fields(run)}


@pytest.fixture(scope="module")
def runs():
    return {"case1": _short("case1", 16.0), "case1-early": _short("case1", 8.0), "case3": _short("case3", 16.0),
            "case7-clean": _short("case7", 8.0, noise_px=0.0)}


def _verdict(runs, claim, **as_case):
    """The verdict of ``claim`` with each case name judged on the run given for it."""
    results = {case: runs[run][0] for case, run in as_case.items()}
    tels = {case: runs[run][1] for case, run in as_case.items()}
    return judge(results, tels)[claim][1]


def test_case1_converges_within_10_to_20_s_and_a_run_stopped_at_8_s_has_not(runs):
    assert _verdict(runs, "case1", case1="case1") == "match"
    assert _verdict(runs, "case1", case1="case1-early") == "no"


def test_case3s_attitude_vibration_is_over_twice_case1s_and_case1_against_itself_is_not(runs):
    assert _verdict(runs, "case3", case1="case1", case3="case3") == "match"
    assert _verdict(runs, "case3", case1="case3", case3="case1") == "no"


def test_case4_below_case3s_vibration_passes_and_case3_itself_does_not(runs):
    assert _verdict(runs, "case4", case3="case3", case4="case1") == "match"
    assert _verdict(runs, "case4", case3="case3", case4="case3") == "no"


def test_case7s_averaged_image_paths_are_straight_and_case1s_turning_descent_is_not(runs):
    # Case 7 without its 2 px noise (with it, the paths are the noise's: docs/reproduction.md);
    # Case 1 turns 0.2 pi on its way down: its image paths are arcs
    assert _verdict(runs, "case7", case7="case7-clean") == "match"
    assert _verdict(runs, "case7", case7="case1") == "no"
