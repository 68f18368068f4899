"""What ``ibvs-sitl run`` says of a slow lockstep link: the plant's newest lockstep event."""

from ibvs_sitl.orchestrator import Observer


def test_the_newest_lockstep_event_since_the_release_is_the_note():
    obs = Observer()
    obs.events += [{"time_us": 500_000, "text": "lockstep slow: 30 ms/exchange, 0.13x real time"},
                   {"time_us": 900_000, "text": "armed"},
                   {"time_us": 1_500_000, "text": "lockstep fast again: 0.4 ms/exchange, 6.1x"}]
    assert obs.lockstep_note() == "lockstep fast again: 0.4 ms/exchange, 6.1x"
    assert obs.lockstep_note(since_s=2.0) is None  # nothing said in flight: no summary line
    obs.events.append({"time_us": 4_000_000, "text": "lockstep slow: 105 ms/exchange, 0.04x real time"})
    assert obs.lockstep_note(since_s=2.0) == "lockstep slow: 105 ms/exchange, 0.04x real time"
