"""sitl-plant against third-party peers: MAVProxy over MAVLink, a Zenoh subscriber process for frames."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ibvs_sitl.case import load_case
from sitl_plant.mavlink_server import PARAMS
from tests.processes import free_port, free_tcp_port, plant_args, running

pytestmark = pytest.mark.process

HOVER_CASE = Path(__file__).parents[1] / "cases" / "hover1m.toml"
FRAME_PEER = Path(__file__).parents[1] / "peers" / "frame_subscriber.py"


def test_mavproxy_connects_and_sees_the_vehicle_online(tmp_path):
    # MAVProxy comes with the test extra (pyproject.toml: mavproxy 1.8.74, whose dependencies leave
    # headless OpenCV alone); without it this test fails: it is a declared dependency, never skipped
    port = free_port()
    wanted = ["Detected vehicle 1:1", "online system 1", "Mode STABILIZED", f"Received {len(PARAMS)} parameters"]
    mavproxy = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}", "--daemon",
                "--non-interactive", "--nowait", "--default-modules=link,param,mode", "--cmd=set heartbeat 1"]
    with running(plant_args(port, free_tcp_port())):
        with running(mavproxy, cwd=tmp_path, env={"HOME": str(tmp_path)}) as gcs:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline and not all(w in gcs.output() for w in wanted):
                time.sleep(0.2)
            out = gcs.output()
    for w in wanted:
        assert w in out, out


@pytest.mark.parametrize("encoding", ["raw", "jpeg", "ros2"])
def test_zenoh_subscriber_process_gets_frames_at_the_image_rate_with_accurate_landmarks(encoding):
    zenoh_port = free_tcp_port()
    case = load_case(HOVER_CASE)
    with running(plant_args(free_port(), zenoh_port, "--case", str(HOVER_CASE), "--frame-encoding", encoding)) as plant:
        peer = subprocess.run(
            [sys.executable, str(FRAME_PEER), f"tcp/127.0.0.1:{zenoh_port}", "ibvs", encoding, "3.0"],
            capture_output=True, text=True, timeout=60,
        )
        assert peer.returncode == 0, peer.stderr + plant.output()
    result = json.loads(peer.stdout)
    assert result["rate_hz"] == pytest.approx(1 / case.sensing.image_period_s, rel=0.10)
    assert result["sim_rate_hz"] == pytest.approx(1 / 0.033, rel=0.01)
    assert result["bad_frames"] == 0
    assert result["info"]["fx"] == case.camera.fx_px and result["info"]["width"] == case.camera.width_px
    expected = case.camera.observe(case.landmarks.array, np.array(case.start.position_m), case.start.quat)
    found = np.array(result["centroids_px"])
    assert found.shape == expected.shape
    errors = np.linalg.norm(expected[:, None, :] - found[None], axis=2).min(axis=1)
    limit = 0.5 if encoding != "jpeg" else 0.6
    assert errors.max() < limit, errors
