"""Frames on the companion's clock, placed on a flight controller's clock hours off and drifting.

The plant runs in real time with its flight controller's clock 3 h ahead and 50 ppm fast, and
stamps each frame on this computer's ``CLOCK_MONOTONIC`` when it is taken, as a camera driver on
the companion computer does. The companion (``frame_stamps = "companion"``) places the frames on
the FC's clock with its TIMESYNC estimate; every features message says where it put a frame, and
the plant's truth says where the frame is: frame ``n`` was taken at sim time ``n`` image periods.
"""

import dataclasses as dc
import json
import time

import numpy as np
import pytest

from companion.config import load_companion_config
from ibvs_common import topics
from ibvs_common.camera_stream import CameraStream
from ibvs_common.tomlconfig import to_toml
from ibvs_common.zenoh_session import open_session
from sitl_plant.config import load_plant_config
from tests.processes import free_tcp_port
from tests.sitl_run import CASE1, SITL_COMPANION, SITL_PLANT, sitl

pytestmark = pytest.mark.process

OFFSET_S, DRIFT_PPM, IMAGE_PERIOD_US = 3 * 3600.0, 50.0, 33_000


def _configs(tmp_path):
    plant = load_plant_config(SITL_PLANT)
    plant = dc.replace(plant, clock=dc.replace(plant.clock, mode="realtime", fc_offset_s=OFFSET_S, fc_drift_ppm=DRIFT_PPM),
                       frames=dc.replace(plant.frames, stamps="monotonic"))
    companion = load_companion_config(SITL_COMPANION, environ={})
    companion = dc.replace(companion, clock=dc.replace(companion.clock, lockstep=False, frame_stamps="companion"))
    (tmp_path / "plant.toml").write_text(to_toml(plant))
    (tmp_path / "companion.toml").write_text(to_toml(companion))
    return tmp_path / "plant.toml", tmp_path / "companion.toml"


def _true_fc_ns(seq: int) -> int:
    sim_us = seq * IMAGE_PERIOD_US
    return round((OFFSET_S * 1e6 + sim_us * (1 + DRIFT_PPM * 1e-6)) * 1000)


def test_frames_stamped_on_the_companions_clock_land_within_2_ms_of_their_place_on_a_drifting_fc_clock(tmp_path):
    """Within 2 ms, plus however far the realtime plant's pacing (its FC clock against the wall
    clock) strays from a straight line: a busy host's share, printed beside the error."""
    plant_toml, companion_toml = _configs(tmp_path)
    status = tmp_path / "status.json"
    placed = []  # (arrival wall s, FC ns the companion gave the frame)
    features_port = free_tcp_port()  # the companion's own: Zenoh peers route nothing for others
    taken = {}  # frame seq -> its CLOCK_MONOTONIC stamp (ns), as the plant put it on the frame
    stream = CameraStream.of_namespace("ibvs", "raw")

    def on_frame(sample):
        frame = stream.decode(sample.payload.to_bytes())
        taken[frame.seq] = frame.stamp_ns

    with sitl(CASE1, plant_extra=("--config", str(plant_toml)),
              companion_extra=("--config", str(companion_toml), "--status-file", str(status),
                               "--zenoh-listen", f"tcp/127.0.0.1:{features_port}")) as run:
        with open_session("peer", connect=[f"tcp/127.0.0.1:{features_port}"]) as session, \
                open_session("peer", connect=[f"tcp/127.0.0.1:{run.zenoh_port}"]) as plant_session:
            plant_session.declare_subscriber(stream.image, on_frame)
            session.declare_subscriber(topics.companion_features("ibvs"), lambda sample: placed.append(
                (time.monotonic(), json.loads(sample.payload.to_bytes()))))
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline and not any(
                    "points" in m and t > placed[0][0] + 12 for t, m in placed if placed):
                time.sleep(0.2)
            state = json.loads(status.read_text())
    used = [(t, m["stamp_ns"]) for t, m in placed if "points" in m]
    assert used, f"no frame was used: {placed[:3]} {state}"
    start = used[0][0]
    late = [stamp for t, stamp in used if t > start + 10]  # after 10 s of TIMESYNC
    assert len(late) > 20
    errors_ms = []
    for stamp in late:
        seq = round((stamp / 1000 - OFFSET_S * 1e6) / (1 + DRIFT_PPM * 1e-6) / IMAGE_PERIOD_US)
        errors_ms.append((stamp - _true_fc_ns(seq)) / 1e6)
    # the plant's FC clock is sim time, and sim time follows the wall clock only as well as the
    # realtime plant keeps pace: on a host whose cores are busy it falls behind by bursts, and no
    # estimate can place frames better than that clock is a straight line in CLOCK_MONOTONIC
    seqs = np.array(sorted(taken), dtype=float)
    stamps = np.array([taken[int(k)] for k in seqs], dtype=float)
    sim_ns = seqs * IMAGE_PERIOD_US * 1000
    pacing_ms = float(np.abs(stamps - np.polyval(np.polyfit(sim_ns, stamps, 1), sim_ns)).max()) / 1e6
    print(f"\nframe placement error after 10 s: {len(errors_ms)} frames, mean {sum(errors_ms) / len(errors_ms):.3f} ms, "
          f"worst {max(map(abs, errors_ms)):.3f} ms; the plant's pacing off a straight line by {pacing_ms:.3f} ms at worst; "
          f"status {state}")
    assert max(map(abs, errors_ms)) < 2.0 + pacing_ms, (sorted(errors_ms)[-5:], pacing_ms)
    # the status shows the estimate: FC minus CLOCK_MONOTONIC (3 h less the host's uptime at the
    # plant's start), the drift against this host's clock, and the round trip it is measured with
    assert {"fc_clock_offset_s", "fc_clock_drift_ppm", "timesync_round_trip_ms"} <= set(state), state
    assert abs(state["fc_clock_offset_s"]) <= OFFSET_S and state["timesync_round_trip_ms"] < 50
