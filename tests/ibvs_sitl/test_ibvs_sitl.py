"""``ibvs-sitl`` as a real process: summary, run folder, and the orchestration of its children."""

import pytest
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


from tests.conftest import CASES

pytestmark = pytest.mark.process

SUMMARY_KEYS = {
    "case", "controller", "output_mode", "control_rate_hz", "sim_time_s", "wall_time_s", "real_time_factor", "converged",
    "convergence_time_s", "final_position_error_m", "final_yaw_error_rad", "final_feature_error",
    "max_tilt_rad", "residual_p2p_m", "frames_published", "frames_used", "setpoints_received",
    "failsafe_events",
}
CMD = [sys.executable, "-m", "ibvs_sitl.cli"]


def _processes_with(text: str) -> list[int]:
    """PIDs whose command line contains ``text``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(entry.name))
            except OSError:
                pass
    return pids


def _namespace(folder: Path) -> str:
    line = (folder / "plant.log").read_text().splitlines()[0]
    return line.split("zenoh=")[1].split()[0]


def _run(tmp_path, *args, timeout=180):
    return subprocess.run([*CMD, "run", *args, "--out", str(tmp_path)], capture_output=True, text=True, timeout=timeout)


def test_sitl_run_json_summary_folder_and_no_children_left(tmp_path):
    proc = _run(tmp_path, "--json", "--duration", "3")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert set(summary) - {"lockstep_link"} == SUMMARY_KEYS | {"run_folder"}  # that one only on a slow link
    run_folder = Path(summary.pop("run_folder"))
    assert summary["case"] == "case1" and summary["output_mode"] == "rates" and summary["sim_time_s"] >= 2.9
    assert summary["control_rate_hz"] == 250.0  # body rates' default: a setpoint every 4 physics steps
    assert summary["frames_used"] > 0 and summary["setpoints_received"] >= 0.97 * 250 * 3
    assert len(summary["final_feature_error"]) == 4
    (folder,) = tmp_path.glob("case1-rates-*")
    assert folder == run_folder
    assert {"telemetry.npz", "summary.json", "figure.png", "plant.log", "companion.log", "plant.toml", "companion.toml"} <= {p.name for p in folder.iterdir()}
    assert json.loads((folder / "summary.json").read_text()) == summary
    assert _processes_with(str(folder)) == []  # each child's command line names its config in the run folder


def test_in_process_run_and_table_output(tmp_path):
    proc = _run(tmp_path, "--in-process", "--duration", "2", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "converged" in proc.stdout and "output_mode             in-process" in proc.stdout


def test_fail_unconverged_exits_4_for_a_run_too_short_to_converge_and_0_without_it(tmp_path):
    short = _run(tmp_path, "--in-process", "--duration", "2", "--no-progress", "--fail-unconverged")
    assert short.returncode == 4 and "did not converge" in short.stderr, short.stderr
    assert _run(tmp_path, "--in-process", "--duration", "2", "--no-progress").returncode == 0


def test_two_runs_in_parallel_do_not_collide(tmp_path):
    procs = [subprocess.Popen([*CMD, "run", "--json", "--duration", "2", "--out", str(tmp_path / str(i))],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    results = [p.communicate(timeout=240) for p in procs]
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, err
        summary = json.loads(out)
        assert summary["frames_used"] > 0 and summary["setpoints_received"] >= 0.95 * 250 * 2
    namespaces = {_namespace(next((tmp_path / str(i)).glob("case1-*"))) for i in range(2)}
    assert len(namespaces) == 2


def test_zenoh_router_topology(tmp_path):
    proc = _run(tmp_path, "--json", "--duration", "2", "--zenoh-router")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["frames_used"] > 0


def _start_and_wait_for_children(tmp_path):
    proc = subprocess.Popen([*CMD, "run", "--duration", "60", "--no-progress", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        folders = list(tmp_path.glob("case1-*"))
        if folders and (folders[0] / "companion.log").exists() and "event=state" in (folders[0] / "companion.log").read_text():
            return proc, folders[0]
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("the run did not start")


def test_crashed_child_is_reported_with_exit_code_and_log_tail_and_the_other_is_ended(tmp_path):
    proc, folder = _start_and_wait_for_children(tmp_path)
    (companion,) = [pid for pid in _processes_with(str(folder)) if "companion.daemon" in Path(f"/proc/{pid}/cmdline").read_text()]
    os.kill(companion, signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "ibvs-companion exited with code -9" in err and "event=state" in err
    assert _processes_with(str(folder)) == []


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_ends_every_child(tmp_path, signum):
    proc, folder = _start_and_wait_for_children(tmp_path)
    assert len(_processes_with(str(folder))) == 2
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert _processes_with(str(folder)) == []


def test_a_killed_ibvs_sitl_leaves_no_plant_or_companion_running(tmp_path):
    # a harness that stops ibvs-sitl with SIGKILL (or SIGTERM, then SIGKILL after its grace time)
    # used to leave both children running: they are in sessions of their own, out of its group
    proc, folder = _start_and_wait_for_children(tmp_path)
    assert len(_processes_with(str(folder))) == 2
    proc.kill()
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 15.0
    while _alive(_processes_with(str(folder))) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _alive(_processes_with(str(folder)))
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert left == []


def _alive(pids: list[int]) -> list[int]:
    """Those of ``pids`` that are not zombies (an orphan's reaper may be slow)."""
    alive = []
    for pid in pids:
        try:
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                alive.append(pid)
        except OSError:
            pass
    return alive


def test_bad_case_file_exits_2_with_the_reason(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[case]\nbase = "{CASES / "case1.toml"}"\n[vehicle]\nmass = 3\n')
    proc = _run(tmp_path, str(bad))
    assert proc.returncode == 2
    assert "unknown key" in proc.stderr


def test_realtime_clock_runs_at_wall_speed(tmp_path):
    proc = _run(tmp_path, "--json", "--duration", "2", "--realtime")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert 0.8 <= summary["real_time_factor"] <= 1.1 and summary["frames_used"] > 0


def test_an_ardupilot_binary_that_is_not_there_is_named(tmp_path):
    missing = _run(tmp_path, "--flight-stack", "ardupilot", "--ardupilot-bin", str(tmp_path / "arducopter"))
    assert missing.returncode == 2 and "no such file" in missing.stderr, missing.stderr
    other_stack = _run(tmp_path, "--ardupilot-bin", str(tmp_path / "arducopter"))
    assert other_stack.returncode == 2 and "--ardupilot-bin needs --flight-stack ardupilot" in other_stack.stderr
