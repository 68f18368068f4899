"""The ``ibvs-sitl`` command, run as a real process."""

import json
import subprocess
import sys

from tests.conftest import CASES

SUMMARY_KEYS = {
    "case", "controller", "output_mode", "sim_time_s", "wall_time_s", "real_time_factor", "converged",
    "convergence_time_s", "final_position_error_m", "final_yaw_error_rad", "final_feature_error",
    "max_tilt_rad", "residual_p2p_m", "frames_published", "frames_used", "setpoints_received",
    "failsafe_events",
}


def _ibvs_sitl(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "sitl_plant.ibvs_sitl", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_run_json_prints_one_summary_object_and_writes_the_run_folder(tmp_path):
    proc = _ibvs_sitl("run", str(CASES / "case1.toml"), "--json", "--duration", "2", "--out", str(tmp_path), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(summary) == SUMMARY_KEYS
    assert summary["case"] == "case1" and summary["sim_time_s"] >= 1.99
    assert len(summary["final_feature_error"]) == 4
    (folder,) = tmp_path.glob("case1-*")
    assert {p.name for p in folder.iterdir()} == {"telemetry.npz", "summary.json", "figure.png"}
    assert json.loads((folder / "summary.json").read_text()) == summary


def test_bad_case_file_exits_2_with_the_reason(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[case]\nbase = "{CASES / "case1.toml"}"\n[vehicle]\nmass = 3\n')
    proc = _ibvs_sitl("run", str(bad), cwd=tmp_path)
    assert proc.returncode == 2
    assert "unknown key" in proc.stderr
