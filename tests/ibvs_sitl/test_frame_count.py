"""The run summary's frames published: counted over the same window as the frames used, from the
truth records' count and recent stamps, even where records were dropped."""

from ibvs_sitl.orchestrator import frames_stamped_by

FRAME_NS = 33_333_333  # 30 Hz, from a release at 4.002 s
RELEASE_NS = 4_002_000_000


def _records(every_us: int = 20_000, until_us: int = 6_000_000, drop=lambda t: False) -> list[dict]:
    """Truth records every ``every_us`` as the plant sends them: frames out by then, the last 16 stamps."""
    stamps = [RELEASE_NS + n * FRAME_NS for n in range(100)]
    out = []
    for t_us in range(0, until_us + 1, every_us):
        sent = [s for s in stamps if s <= t_us * 1000]
        if not drop(t_us):
            out.append({"time_us": t_us, "frames_published": len(sent), "recent_frame_stamps_ns": sent[-16:]})
    return out


def test_the_frames_in_a_window_are_those_stamped_in_it_the_release_frame_included():
    records = _records()
    end_ns = RELEASE_NS + 1_500_000_000
    taken = frames_stamped_by(records, end_ns) - frames_stamped_by(records, RELEASE_NS - 1)
    assert taken == 1_500_000_000 // FRAME_NS + 1  # frames 0..45, at 0 and at 1.5 s both in
    assert frames_stamped_by(records, RELEASE_NS - 1) == 0 and frames_stamped_by(records, RELEASE_NS) == 1


def test_dropped_records_change_nothing():
    whole = _records()
    holes = _records(drop=lambda t_us: (t_us // 20_000) % 3 != 0)  # two records in three lost
    for t_ns in (RELEASE_NS - 1, RELEASE_NS, RELEASE_NS + 7 * FRAME_NS, RELEASE_NS + 7 * FRAME_NS + 1, 5_500_000_000):
        assert frames_stamped_by(holes, t_ns) == frames_stamped_by(whole, t_ns)
