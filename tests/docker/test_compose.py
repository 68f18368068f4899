"""The SITL pair in containers on a real Docker engine: docker/compose.yaml, under load, and faults.

Every compose project gets a name of its own and is taken down with ``down -v``; each test checks
that no container, network or volume of its project is left. Skipped, with the reason, where no
Docker engine answers.
"""

import json
import subprocess
import time

import pytest

from tests.docker.conftest import busy_cores

pytestmark = [pytest.mark.process, pytest.mark.docker]


def test_compose_flies_case1_to_convergence_on_a_host_whose_cores_are_all_busy(project):
    # a shared CI host: every core spun by other processes for the whole run (lockstep: the same
    # flight, only slower); health checks, start-up and shutdown must still meet their timeouts
    p = project()
    started = time.monotonic()
    with busy_cores(), p.health_watched("recorder") as health:
        proc = p.compose("up", "--abort-on-container-exit", "--exit-code-from", "recorder", timeout=900)
    wall = time.monotonic() - started
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    # healthy once started, and so to its exit: through the flight and while it wrote the run folder
    assert "healthy" in health and "unhealthy" not in health, health
    summary = json.loads((p.folder / "summary.json").read_text())
    assert summary["converged"] is True and 10.0 <= summary["convergence_time_s"] <= 20.0, summary
    assert {"plant.toml", "companion.toml", "plant.log", "companion.log", "figure.png", "telemetry.npz"} <= {f.name for f in p.folder.iterdir()}
    companion_log = (p.folder / "companion.log").read_text()
    assert "event=request what=land" in companion_log and "event=stop exit_code=0" in companion_log  # docker stop -> LAND, exit 0
    print(f"compose Case 1: {wall:.0f} s wall, run real-time factor {summary['real_time_factor']}")


def test_companion_cut_off_for_2_s_makes_the_plant_land_on_its_offboard_failsafe(project):
    # real-time clock, as on a vehicle: in lockstep the plant's clock would wait for the missing
    # setpoints (1 s, then real-time pacing), so a 2 s cut costs only ~1 s of sim time and is ridden
    # through (README, Docker)
    p = project(DURATION=20, CLOCK="realtime")
    proc = p.compose("up", "-d")
    assert proc.returncode == 0, proc.stderr
    p.wait_released(after_s=6.0)
    network = f"{p.name}_sitl"
    assert subprocess.run(["docker", "network", "disconnect", network, p.container("companion")]).returncode == 0
    time.sleep(2.0)
    assert subprocess.run(["docker", "network", "connect", "--alias", "companion", network, p.container("companion")]).returncode == 0
    code = subprocess.run(["docker", "wait", p.container("recorder")], capture_output=True, text=True, timeout=300).stdout.strip()
    assert code == "0", p.compose("logs", "--tail", "40").stdout
    events = json.loads((p.folder / "summary.json").read_text())["failsafe_events"]
    assert any("failsafe: offboard setpoints lost" in e for e in events), events
    touchdowns = [float(e.split("touchdown at ")[1].split()[0]) for e in events if "touchdown at" in e]
    # the plant's failsafe lands it, and the companion never takes it back: whether the cut also
    # outlasted its 3 s FCU heartbeat timeout (heartbeats come at 1 Hz, so a 2 s cut is a 2-4 s
    # gap) or not, it sees the FCU out of OFFBOARD (or back after a flight) and sends nothing more
    assert touchdowns and max(touchdowns) <= 1.0 and any("landed, disarmed" in e for e in events), events
    plant_log = (p.folder / "plant.log").read_text()
    assert "mode AUTO_LAND -> OFFBOARD" not in plant_log and "mode AUTO_RTL -> OFFBOARD" not in plant_log
    companion_log = (p.folder / "companion.log").read_text()
    assert "to=DONE" in companion_log or "to=LANDING" in companion_log, companion_log[-3000:]  # LANDING: its frames went stale


def test_plant_killed_and_restarted_the_companion_starts_up_again_and_flies(project):
    p = project(DURATION=120)
    assert p.compose("up", "-d").returncode == 0
    p.wait_released(after_s=3.0)
    assert subprocess.run(["docker", "kill", p.container("plant")], capture_output=True).returncode == 0
    time.sleep(4.0)  # longer than the companion's 3 s FCU heartbeat timeout
    assert subprocess.run(["docker", "start", p.container("plant")], capture_output=True).returncode == 0
    deadline = time.monotonic() + 120
    plant_log = companion_log = ""
    while time.monotonic() < deadline:
        plant_log = subprocess.run(["docker", "logs", p.container("plant")], capture_output=True, text=True).stderr
        companion_log = (p.folder / "companion.log").read_text()
        if plant_log.count("released from hold") >= 2:
            break
        time.sleep(1.0)
    assert plant_log.count("released from hold") >= 2, plant_log[-3000:] + companion_log[-3000:]
    lost = companion_log.index("to=WAIT_FCU")
    assert "to=ACTIVE" in companion_log[lost:]  # the whole start-up again, on the restarted plant
