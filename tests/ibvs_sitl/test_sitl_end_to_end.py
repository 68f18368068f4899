"""Case 1 flown by two real processes, lockstep: sitl-plant + ibvs-companion over UDP MAVLink and Zenoh."""

import numpy as np
import pytest

from tests.sitl_run import errors_after_release, sitl

pytestmark = pytest.mark.process

RUN_S = 22.0  # sim seconds after release


def _fly(companion_extra=(), plant_extra=()):
    with sitl(plant_extra=plant_extra, companion_extra=companion_extra) as run:
        run.wait_sim_time(1.5)
        t0 = run.release_time()
        run.wait_sim_time(t0 + RUN_S)
        return errors_after_release(run), run.companion.output()


@pytest.fixture(scope="module")
def rates_run():
    return _fly(("--output-mode", "rates"))


def _assert_case1_converged(result):
    (t, err, yaw_err, _), log = result
    after = t >= 20.0
    assert after.sum() > 50, "the run did not reach t = 20 s"
    assert err[after].max() <= 0.05, (err[after].max(), log[-2000:])
    assert np.abs(yaw_err[after]).max() <= 0.02


def test_case1_rates_mode_converges(rates_run):
    _assert_case1_converged(rates_run)
    assert "torque_saturations=0" in rates_run[1]


def test_case1_torque_mode_converges_and_matches_rates_mode(rates_run):
    torque_run = _fly(("--output-mode", "torque"))
    _assert_case1_converged(torque_run)
    (t_r, _, _, p_r), (t_t, _, _, p_t) = rates_run[0], torque_run[0]
    n = min(len(t_r), len(t_t))
    assert np.allclose(t_r[:n], t_t[:n])
    difference = np.linalg.norm(p_r[:n] - p_t[:n], axis=1).max()
    print(f"largest rates-vs-torque position difference: {difference:.2e} m")
    assert difference < 1e-6  # measured 3.7e-8 m: float32 setpoints, the rate loop inverted exactly


@pytest.mark.parametrize("companion_flags, plant_flags", [
    # a ROS 2 camera over rmw_zenoh: sensor_msgs/Image rgb8, and image_transport's compressed JPEG
    # (this project's JPEG frames fly case1-tags: test_case1_over_apriltags_through_a_real_cameras_eyes_converges)
    (("--ros2-topic", "/camera/image_raw"), ("--frame-encoding", "ros2", "--ros2-format", "rgb8")),
    (("--ros2-topic", "/camera/image_raw/compressed"), ("--frame-encoding", "ros2", "--ros2-format", "jpeg")),
], ids=["ros2-rgb8", "ros2-compressed"])
def test_case1_with_ros2_frames(companion_flags, plant_flags):
    _assert_case1_converged(_fly(companion_flags, plant_flags))


def test_case1_level_mode_with_realistic_drag_through_ibvs_sitl(tmp_path):
    import json
    import subprocess
    import sys

    from tests.conftest import CASES

    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", str(CASES / "case1-level.toml"), "--json",
                           "--duration", "20", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["controller"] == "level" and summary["converged"]
    assert summary["convergence_time_s"] <= 15.0
    assert summary["residual_p2p_m"] <= 0.01


def test_case1_at_250_hz_setpoints_converges_with_lockstep_exchanges_at_that_rate(tmp_path):
    """Physics and the FC's rate loop at 1 kHz, HIGHRES_IMU and the companion's answers at 250 Hz."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--control-rate", "250", "--json",
                           "--duration", "20", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["converged"] and summary["final_position_error_m"] <= 0.05, summary
    assert summary["final_yaw_error_rad"] <= 0.02
    assert 4500 <= summary["setpoints_received"] <= 5500  # 250 Hz for 20 s, not 1 kHz


def test_case1_over_a_cluttered_field_under_a_passing_cloud_converges(tmp_path):
    # every frame of this case shows 6-7 bright blobs for 4 landmarks (docs/reliability.md): before
    # clutter rejection each was "extra landmark" and the run never got its first features; the
    # cloud at 5 s darkens the discs below the threshold until auto exposure makes up for it
    summary, log = _run_case(tmp_path, "case1-clutter", "16")
    assert summary["converged"] and summary["final_position_error_m"] <= 0.05, summary
    assert summary["failsafe_events"] == [] and summary["frames_published"] - summary["frames_used"] <= 4, summary
    assert "extra landmark" not in log and 'reason="missing landmark: 0 blobs' in log  # the cloud's frames, logged once


def test_case1_over_apriltags_through_a_real_cameras_eyes_converges(tmp_path):
    # lens distortion, motion blur, shot and read noise, vignetting, JPEG, a cloud at 8 s
    summary, log = _run_case(tmp_path, "case1-tags", "12")
    assert summary["converged"] and summary["final_position_error_m"] <= 0.05, summary
    assert summary["failsafe_events"] == [] and summary["frames_published"] - summary["frames_used"] <= 2, summary


def _run_case(tmp_path, name, duration):
    import json
    import subprocess
    import sys

    from tests.conftest import CASES

    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", str(CASES / f"{name}.toml"), "--json",
                           "--duration", duration, "--out", str(tmp_path)], capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), (next(tmp_path.glob(f"{name}-*")) / "companion.log").read_text()
