"""The companion's ArduPilot path against the plant playing ArduCopter (``--autopilot ardupilot``):
the stack found from the heartbeat, GUIDED_NOGPS asked as ArduPilot numbers it (never PX4's 6,
which is ArduCopter's RTL), the streams asked for (ArduCopter sends only HEARTBEAT unasked) and
asked again after a flight-controller restart, and Case 1 flown to convergence."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ibvs_common.mavlink_io import mavutil
from tests.processes import free_port, free_tcp_port, plant_args, running
from tests.sitl_plant.test_plant_clients import _mavlogdump

pytestmark = pytest.mark.process

mav = mavutil.mavlink
HOVER_CASE = str(Path(__file__).parents[1] / "cases" / "hover1m.toml")


@pytest.fixture(scope="module")
def ardupilot_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ardupilot")
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--flight-stack", "ardupilot", "--json",
                           "--duration", "20", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    return summary, Path(summary["run_folder"])


def test_case1_converges_with_the_plant_playing_arducopter(ardupilot_run):
    summary, _ = ardupilot_run
    assert summary["converged"] and summary["convergence_time_s"] <= 16.0, summary
    assert summary["final_position_error_m"] <= 0.03 and summary["failsafe_events"] == []


def test_auto_finds_ardupilot_from_the_heartbeat_and_asks_streams_and_guided_nogps(ardupilot_run):
    _, folder = ardupilot_run
    log = (folder / "companion.log").read_text()
    assert "event=flight_stack name=ardupilot" in log
    commands = [m["data"] for m in _mavlogdump(folder / "companion.tlog", "COMMAND_LONG")]
    modes = [c["param2"] for c in commands if c["command"] == mav.MAV_CMD_DO_SET_MODE]
    assert modes and set(modes) == {20.0}  # GUIDED_NOGPS, never 6 (RTL on ArduCopter)
    intervals = {(c["param1"], c["param2"]) for c in commands if c["command"] == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert intervals == {(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 4000.0), (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 4000.0)}
    imu = _mavlogdump(folder / "companion.tlog", "HIGHRES_IMU")
    stamps = [m["data"]["time_usec"] for m in imu[-100:]]
    # 250 Hz, as asked; a 0 is a sample the lockstep plant sent again while its answer was late (a loaded machine)
    assert {b - a for a, b in zip(stamps, stamps[1:])} - {0} == {4000}


def test_the_px4_plant_is_found_as_px4_and_asked_no_streams(tmp_path):
    port = free_port()
    companion = [sys.executable, "-m", "companion.daemon", "--mavlink", f"udpout:127.0.0.1:{port}",
                 "--zenoh-connect", f"tcp/127.0.0.1:{free_tcp_port()}", "--tlog", str(tmp_path / "c.tlog")]
    with running(plant_args(port, free_tcp_port())):
        with running(companion) as proc:
            deadline = time.monotonic() + 20
            while "event=flight_stack" not in proc.output() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(0.5)
    assert "event=flight_stack name=px4" in proc.output()
    commands = [m["data"]["command"] for m in _mavlogdump(tmp_path / "c.tlog", "COMMAND_LONG")]
    assert mav.MAV_CMD_SET_MESSAGE_INTERVAL not in commands  # PX4 streams what the companion needs unasked


def test_streams_are_asked_again_after_the_flight_controller_restarts(tmp_path):
    port, zenoh = free_port(), free_tcp_port()
    plant = plant_args(port, zenoh, "--autopilot", "ardupilot")
    companion = [sys.executable, "-m", "companion.daemon", "--mavlink", f"udpout:127.0.0.1:{port}",
                 "--zenoh-connect", f"tcp/127.0.0.1:{zenoh}", "--tlog", str(tmp_path / "c.tlog")]

    def imu_count() -> int:
        tlog = tmp_path / "c.tlog"
        return len(_mavlogdump(tlog, "HIGHRES_IMU")) if tlog.exists() and tlog.stat().st_size else 0

    with running(companion) as proc:
        with running(plant):  # streaming after the first request (a busy host takes a while to start)
            deadline = time.monotonic() + 30
            while imu_count() <= 500 and time.monotonic() < deadline:
                time.sleep(0.5)
        first = imu_count()
        assert first > 500, proc.output()
        time.sleep(1.0)
        with running(plant):  # a fresh ArduCopter: HEARTBEAT only, until asked again
            deadline = time.monotonic() + 20
            while imu_count() < first + 500 and time.monotonic() < deadline:
                time.sleep(0.5)
    log = proc.output()
    assert imu_count() >= first + 500, log
    assert log.count("event=request what=streams") >= 2 and "IMU stream silent" in log


def test_a_real_arducopter_binary_runs_in_a_private_network_namespace(tmp_path):
    # an "arducopter" that writes the network interfaces it sees and exits: ArduPilot binds its
    # TCP ports on every interface, so the run goes where there is only a loopback
    from ibvs_sitl.px4_sitl import private_network_command

    if private_network_command(["cases"]) is None:
        pytest.skip("unshare cannot make a network namespace here (the CLI then says so and stays on the host's network)")
    seen = tmp_path / "interfaces"
    binary = tmp_path / "arducopter"
    binary.write_text(f"#!{sys.executable}\nimport socket, sys\nopen({str(seen)!r}, 'w').write(repr(socket.if_nameindex()))\n"
                      "sys.exit(3)\n")
    binary.chmod(0o755)
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--flight-stack", "ardupilot", "--ardupilot-bin",
                           str(binary), "--duration", "2", "--out", str(tmp_path / "runs")], capture_output=True, text=True, timeout=120)
    assert "arducopter exited with code 3" in proc.stderr and proc.returncode == 1, proc.stderr
    assert seen.read_text() == "[(1, 'lo')]"
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--flight-stack", "ardupilot", "--ardupilot-bin",
                           str(binary), "--duration", "2", "--host-network", "--out", str(tmp_path / "runs")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and seen.read_text() != "[(1, 'lo')]"  # --host-network: the host's interfaces
