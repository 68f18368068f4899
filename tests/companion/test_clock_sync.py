"""The FC's clock from TIMESYNC: offset and drift followed through jittery and lost round trips."""

import numpy as np
import pytest

from companion.clock_sync import ClockSync

OFFSET_NS = 3 * 3600 * 10**9  # the FC booted 3 h before this computer's clock began
DRIFT = 50e-6  # and its crystal runs 50 ppm fast


def fc_of(local_ns):
    return OFFSET_NS + local_ns + int(DRIFT * local_ns)


def _round_trips(seconds, rng):
    """Requests every 0.5 s: 0.2-2 ms each way, every sixth answer delayed by 20-200 ms (a busy link)."""
    for k in range(int(seconds / 0.5)):
        ts1 = int(1e9 + k * 0.5e9)
        up, down = rng.uniform(0.2e6, 2e6, 2).astype(int)
        if k % 6 == 1:
            down += int(rng.uniform(20e6, 200e6))
        yield ts1, fc_of(ts1 + up), ts1 + up + down


def test_an_fc_clock_hours_off_and_50_ppm_fast_is_followed_to_a_millisecond_within_10_s():
    sync = ClockSync()
    assert sync.to_fc(0) is None and not sync.ready
    rng = np.random.default_rng(4)
    trips = list(_round_trips(10.0, rng))
    slow = sum(t4 - ts1 > 10e6 for ts1, _, t4 in trips)
    for ts1, tc1, t4 in trips:
        sync.add(ts1, tc1, t4)
    assert slow == 4 and sync.rejected == 3  # the delayed answers are left out (the first before the rule could judge it)
    for local in (10.5e9, 11e9, 12e9):  # now, and frames up to 2 s after the last answer
        assert abs(sync.to_fc(int(local)) - fc_of(int(local))) < 1e6  # ns: 1 ms, half the frame age's budget
    assert sync.drift_ppm == pytest.approx(50.0, abs=40)  # 10 s of ms-jittered samples: the drift's sign and size
    for ts1, tc1, t4 in _round_trips(60.0, rng):
        sync.add(ts1, tc1, t4)
    assert abs(sync.to_fc(int(62e9)) - fc_of(int(62e9))) < 0.5e6
    assert sync.drift_ppm == pytest.approx(50.0, abs=20)  # a 32 s window of +-0.9 ms mid-points: ~7 ppm s.d.


def test_without_drift_estimates_one_answer_is_enough_and_a_negative_round_trip_is_refused():
    sync = ClockSync()
    assert not sync.add(2000, 5000, 1000)  # answered before it was asked: another clock's answer
    assert sync.add(1000, OFFSET_NS + 1500, 2000)
    assert sync.to_fc(1500) == OFFSET_NS + 1500 and sync.drift_ppm == 0.0 and sync.round_trip_ns == 1000
