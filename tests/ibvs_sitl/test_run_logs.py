"""What a run leaves for the tools people open runs with, read by those tools: MAVProxy watching
the run as a ground station (``ibvs-sitl run --gcs``), ``mavlogdump.py`` on the companion's
``.tlog``, the ``mcap`` reader (with its ROS 2 decoder) on the bag, numpy on ``telemetry.npz``."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ibvs_sitl.mcap_log import TOPICS
from tests.processes import free_port, running
from tests.sitl_plant.test_plant_clients import _mavlogdump, _mavloss

pytestmark = pytest.mark.process

DURATION_S = 4.0


@pytest.fixture(scope="module")
def watched_run(tmp_path_factory):
    """``ibvs-sitl run case1 --gcs`` with MAVProxy listening on the ground-station link."""
    tmp = tmp_path_factory.mktemp("watched")
    gcs_port = free_port()
    mavproxy = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon",
                "--non-interactive", "--nowait", "--default-modules=link", f"--state-basedir={tmp}", "--cmd=set heartbeat 1"]
    with running(mavproxy, cwd=tmp, env={"HOME": str(tmp)}) as gcs:
        time.sleep(1.0)  # MAVProxy listening before the plant starts sending
        run = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--json", "--duration", str(DURATION_S),
                              "--out", str(tmp / "runs"), "--gcs", f"udpout:127.0.0.1:{gcs_port}"],
                             capture_output=True, text=True, timeout=300)
        time.sleep(0.5)
        out = gcs.output()
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    return summary, Path(summary["run_folder"]), out, next(tmp.rglob("mav.tlog"))


def test_mavproxy_sees_vehicle_and_companion_with_under_one_percent_loss(watched_run):
    _, _, out, tlog = watched_run
    assert "Detected vehicle 1:1 on link 0" in out, out
    assert "Detected vehicle 1:191 on link 0" in out, out
    loss = _mavloss(tlog)
    packets, lost_pct = loss[(1, 1)]
    assert packets > 20 * DURATION_S and lost_pct < 1.0, loss
    # the companion's packets arrive, but mavloss counts its sequence gaps as loss: its 250 Hz setpoints
    # to 1/1 are (rightly) not forwarded to a ground station, as no MAVLink router forwards them
    assert loss[(1, 191)][0] >= DURATION_S, loss


def test_mavlogdump_reads_the_companion_tlog_both_directions(watched_run):
    summary, folder, _, _ = watched_run
    tlog = folder / "companion.tlog"
    imu = _mavlogdump(tlog, "HIGHRES_IMU")
    setpoints = _mavlogdump(tlog, "SET_ATTITUDE_TARGET")
    assert summary["control_rate_hz"] == 250.0  # the default for body rates; the plant streams HIGHRES_IMU at it
    assert len(imu) >= 250 * DURATION_S and len(setpoints) >= summary["setpoints_received"] * 0.99
    assert setpoints[-1]["data"]["type_mask"] == 128
    assert _mavlogdump(tlog, "HEARTBEAT") and _mavlogdump(tlog, "CAMERA_TRIGGER")


def test_telemetry_npz_is_at_the_control_rate_with_setpoints_and_saturation(watched_run):
    _, folder, _, _ = watched_run
    data = np.load(folder / "telemetry.npz")
    t = data["time_s"]
    assert np.allclose(np.diff(t), 0.001, atol=1e-9) and len(t) == pytest.approx(1000 * DURATION_S, abs=2)
    assert data["saturated"].dtype == bool and data["saturated"].shape == t.shape
    assert np.all(data["setpoint_kind"] == 1)  # body rates + thrust all along in rates mode
    assert np.all((data["setpoint"][:, 3] >= 0) & (data["setpoint"][:, 3] <= 1))
    assert data["commanded_torque_flu_nm"].shape == (len(t), 3) and np.all(data["offboard"] == 1)
    assert data["position_m"].shape == (len(t), 3) and data["velocity_enu_m_s"].shape == (len(t), 3)


def test_the_bag_opens_with_the_mcap_reader_and_decodes_as_ros2(watched_run):
    _, folder, _, _ = watched_run
    with open(folder / "bag" / "bag.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: (summary.schemas[c.schema_id].name, summary.statistics.channel_message_counts[c.id])
                    for c in summary.channels.values()}
        assert {topic: kind for topic, (kind, _) in channels.items()} == TOPICS
        assert channels["/truth/odometry"][1] == pytest.approx(100 * DURATION_S, abs=2)
        assert channels["/fcu/setpoint"][1] == pytest.approx(1000 * DURATION_S, abs=2)
        assert channels["/camera/image/compressed"][1] >= 30 * DURATION_S - 2
        assert channels["/companion/features"][1] >= 30 * DURATION_S - 2
        first = {}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            first.setdefault(channel.topic, (message, decoded))
    data = np.load(folder / "telemetry.npz")
    message, odometry = first["/truth/odometry"]
    p = odometry.pose.pose.position
    assert odometry.header.frame_id == "map" and odometry.child_frame_id == "base_link"
    assert [p.x, p.y, p.z] == pytest.approx(list(data["position_m"][0]), abs=1e-9)
    assert message.log_time == odometry.header.stamp.sec * 10**9 + odometry.header.stamp.nanosec
    _, image = first["/camera/image/compressed"]
    assert image.format == "jpeg" and bytes(image.data[:2]) == b"\xff\xd8"
    _, features = first["/companion/features"]
    assert len(features.data) == 4 and features.layout.dim[0].label == "x_n,y_n,a_n,alpha"
    _, info = first["/camera/camera_info"]
    assert (info.width, info.height) == (320, 240) and info.k[0] == 133.0


def test_torque_fidelity_of_the_emulated_rate_loop_is_exact(watched_run, tmp_path):
    """The tool that measures PX4's rate loop, on a run where the answer is known: the plant's own
    rate loop applies tau = k (rate_sp - gyro) with the companion's k, so applied = commanded at
    lag 0 (float32 setpoints on the wire aside)."""
    summary, folder, _, _ = watched_run
    assert float(np.load(folder / "telemetry.npz")["release_time_s"]) > 0
    plot = tmp_path / "torque.png"
    out = subprocess.run([sys.executable, "-m", "ibvs_sitl.torque_fidelity", str(folder), "--after", "1", "--plot", str(plot)],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    rows = [line.split("|")[1:-1] for line in out.splitlines()[2:]]
    assert [r[0].strip() for r in rows] == ["roll", "pitch", "yaw"], out
    for axis, ratio, lag_ms, correlation, samples in rows:
        assert abs(float(ratio) - 1.0) < 0.005 and float(lag_ms) == 0 and float(correlation) > 0.999, out
        assert int(samples) > 0.8 * summary["control_rate_hz"] * (DURATION_S - 1), out  # a setpoint each, after 1 s
    assert plot.stat().st_size > 10_000
