"""A lockstep run does not depend on when its companion comes up.

Until the companion's first answer the plant sends step 0 again every 0.2 s (wall). Those copies
once carried fresh camera noise each, so the copy a companion happened to catch first depended on
how long it took to start, and on a noisy camera two runs differed from step 0 on. Case 6 (2 px of
noise at 5.5 m) is the hard one: its first frame merges two landmarks, so the companion must get
past a rejected first frame without the plant waiting on the wall clock.
"""

import time

import pytest

from tests.processes import ROOT, Process
from tests.sitl_run import companion_command, sitl

pytestmark = pytest.mark.process

CASE6 = ROOT / "configs" / "cases" / "case6.toml"
SIM_S = 3.0


def _fly(companion_delay_s: float) -> tuple[dict, str]:
    """Case 6 for ``SIM_S`` of sim time, the companion started ``companion_delay_s`` after the plant
    is up; the truth samples by time (us) and the companion's log."""
    with sitl(CASE6, start_companion=False) as run:
        time.sleep(companion_delay_s)
        run.companion = Process(companion_command(run.mavlink_port, run.zenoh_port))
        try:
            run.wait_sim_time(SIM_S)
        finally:
            log = run.companion.output()
            run.companion.stop()
        with run.truth.lock:
            rows = list(run.truth.truth)
        run.release_time()  # it was armed and released
    return {r["time_us"]: (r["position_enu_m"], r["quat_enu_flu"]) for r in rows if r["time_us"] <= SIM_S * 1e6}, log


def test_a_companion_started_late_flies_the_same_run_to_the_digit():
    at_once, log = _fly(0.0)
    late, late_log = _fly(1.5)  # the plant sends step 0 some 7 times more before this one answers
    common = at_once.keys() & late.keys()
    assert len(common) >= 0.9 * SIM_S * 50  # truth at 50 Hz, a sample lost on the way allowed
    assert {t: at_once[t] for t in common} == {t: late[t] for t in common}
    for text in (log, late_log):  # the first frame is unusable, and the run goes on past it
        assert "event=frame_rejected" in text and "to=STREAMING" in text
        assert text.index("event=frame_rejected") < text.index("to=STREAMING")
