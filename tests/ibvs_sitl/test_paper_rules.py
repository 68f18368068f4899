"""The reproduction report's rules, each on short runs in the paper's conditions: each passes on
the case it judges and fails on a run that does not show the claim."""

import dataclasses as dc

import numpy as np
import pytest

from ibvs_sitl.batch import judge
from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize
from tests.conftest import CASES

pytestmark = pytest.mark.simulation


def _short(name, seconds, noise_px=None, paper_conditions=True):
    case = load_case(CASES / f"{name}.toml")
    case = dc.replace(case, info=dc.replace(case.info, duration_s=seconds))
    if noise_px is not None:
        case = dc.replace(case, sensing=dc.replace(case.sensing, noise_px=noise_px))
    run = simulate(case, paper_conditions=paper_conditions)
    return summarize(run, name, 1.0), {f.name: getattr(run, f.name) for f in dc.fields(run)}


@pytest.fixture(scope="module")
def runs():
    return {"case1": _short("case1", 30.0), "case1-early": _short("case1", 8.0), "case3": _short("case3", 16.0),
            "case7-clean": _short("case7", 8.0, noise_px=0.0), "case2": _short("case2", 30.0), "case5": _short("case5", 16.0),
            "case6": _short("case6", 12.0),
            "case1-level": _short("case1-level", 20.0, paper_conditions=False)}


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


def test_case2_slower_with_more_overshoots_passes_and_case1_against_itself_does_not(runs):
    assert _verdict(runs, "case2", case1="case1", case2="case2") == "match"
    assert _verdict(runs, "case2", case1="case1", case2="case1") == "no"


def test_case5_later_than_case1_fails_in_the_papers_conditions_and_passes_against_an_unconverged_case1(runs):
    # the rule can pass: Case 5 judged against a Case 1 that has not converged by 8 s; in the
    # paper's conditions Case 5 converges before Case 1 (docs/reproduction.md, Notes)
    assert _verdict(runs, "case5", case1="case1", case5="case5") == "no"
    assert _verdict(runs, "case5", case1="case5", case5="case1") == "match"


def test_case6s_vehicle_vibrates_less_than_its_image_and_a_run_with_steadier_features_than_position_fails(runs):
    assert _verdict(runs, "case6", case6="case6") == "match"
    # the same flight with its features replaced by s* (held still): the position now varies more
    summary, tel = runs["case6"]
    steady = {**tel, "features": np.repeat(tel["s_star"][None, :], len(tel["features"]), axis=0)}
    assert judge({"case6": summary}, {"case6": steady})["case6"][1] == "no"


def test_case1_level_within_15_s_and_1_cm_passes_and_the_papers_case1_with_its_3_6_cm_tail_does_not(runs):
    # the level mode flies rates (it is not the paper's law), so it runs as shipped, not in the
    # paper's conditions; Case 1 converges in time but its last 10 s span 3.6 cm
    assert _verdict(runs, "case1-level", **{"case1-level": "case1-level"}) == "match"
    assert _verdict(runs, "case1-level", **{"case1-level": "case1"}) == "no"


def test_the_report_keeps_its_hand_written_notes_as_they_are_run_after_run(tmp_path):
    from ibvs_sitl.batch import _report

    report = tmp_path / "reproduction.md"
    report.write_text("an old report\n\n## Notes\n\nWritten by hand.\n")
    _report({}, {}, report, "ibvs-sitl batch")
    first = report.read_text()
    _report({}, {}, report, "ibvs-sitl batch")
    assert first.endswith("\n\n## Notes\n\nWritten by hand.\n") and "\n\n\n" not in first
    assert report.read_text().split("## Notes")[1] == first.split("## Notes")[1]
