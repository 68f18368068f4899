"""sitl-plant against the clients drone people use, as separate processes: MAVSDK (the ``mavsdk``
package from PyPI, the native MAVSDK C++ core) on its default address, and MAVProxy as a ground
station on the plant's ground-station link next to an onboard client."""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ibvs_common.mavlink_io import mavutil, open_link
from tests.ibvs_common.tcp_squatters import squatters
from tests.processes import free_port, free_tcp_port, hello, plant_args, running, wait_for

pytestmark = pytest.mark.process

MAVSDK_PEER = Path(__file__).parents[1] / "peers" / "mavsdk_hover.py"
mav = mavutil.mavlink
HOVER_THRUST = 0.9 * 9.81 / 24.0  # m g / FC_THR_MAX_N of the default vehicle


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_mavsdk_connects_on_its_default_address_arms_flies_offboard_rates_holds_and_lands():
    # the plant's shipped defaults send the onboard link to UDP 14540, MAVSDK's udpin://...:14540;
    # only if something on this machine holds 14540 does the test move both to a free port
    if _udp_port_free(14540):
        port, plant = 14540, [sys.executable, "-m", "sitl_plant.server", "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}"]
    else:
        port = free_port()
        plant = plant_args(0, free_tcp_port(), "--mavlink", f"udpout:127.0.0.1:{port}")
        plant = [a for a in plant if a != "udpin:127.0.0.1:0"]
        plant.remove("--mavlink")
    with running(plant) as proc:
        peer = subprocess.run([sys.executable, str(MAVSDK_PEER), f"udpin://127.0.0.1:{port}", str(HOVER_THRUST), "0.45", "1.0", "3.0"],
                              capture_output=True, text=True, timeout=120)
        log = proc.output()
    report = json.loads(peer.stdout.strip().splitlines()[-1])
    assert report["ok"], f"{report}\n{peer.stderr[-2000:]}\n{log}"
    assert report["steps"] == ["autopilot", "health_all_ok", "armable", "arm", "offboard", "flight mode OFFBOARD", "land",
                               "flight mode LAND", "disarmed"]
    assert report["in_air_during_hold"] and not report["in_air_at_end"]
    low, high = report["hold_altitude_range_m"]
    assert 0.3 < low and high - low < 0.1, report
    assert "landed, disarmed" in log


def _mavloss(tlog: Path) -> dict[tuple[int, int], tuple[int, float]]:
    """pymavlink's mavloss on a tlog: {(sysid, compid): (packets, loss %)}."""
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavloss", str(tlog)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows = {}
    for line in out.stdout.splitlines():
        cells = line.split()
        if len(cells) == 5 and cells[0].isdigit():
            rows[(int(cells[0]), int(cells[1]))] = (int(cells[2]), float(cells[4].rstrip("%")))
    return rows


def _mavlogdump(tlog: Path, types: str) -> list[dict]:
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", types, "--format", "json", str(tlog)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def test_ground_station_link_gets_ground_station_rates_and_sees_the_onboard_client_through_the_routing(tmp_path):
    onboard_port, gcs_port = free_port(), free_port()
    # MAVProxy listens where QGroundControl would (udpin), the plant sends its GCS link there
    mavproxy = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon",
                "--non-interactive", "--nowait", "--default-modules=link,param,mode", f"--state-basedir={tmp_path}",
                "--cmd=set heartbeat 1"]
    with running(mavproxy, cwd=tmp_path, env={"HOME": str(tmp_path)}) as gcs:
        with running(plant_args(onboard_port, free_tcp_port(), "--gcs", f"udpout:127.0.0.1:{gcs_port}")):
            companion = open_link(f"udpout:127.0.0.1:{onboard_port}", 1, 191)
            try:
                deadline = time.monotonic() + 30.0
                while time.monotonic() < deadline and "Detected vehicle 1:191" not in gcs.output():
                    companion.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                    companion.recv_msg()
                    time.sleep(0.2)
                companion.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"ibvs: hello ground station")
                heard_gcs = wait_for(companion, "HEARTBEAT", 10.0, lambda m: m.get_srcSystem() == 255)
                time.sleep(4.0)
            finally:
                companion.close()
        out = gcs.output()
    assert "Detected vehicle 1:1 on link 0" in out, out
    assert "Detected vehicle 1:191 on link 0" in out, out
    assert heard_gcs.type == mav.MAV_TYPE_GCS  # and back: MAVProxy's heartbeat reached the onboard link
    tlog = next(tmp_path.rglob("mav.tlog"))
    loss = _mavloss(tlog)
    assert loss[(1, 1)][0] > 200 and loss[(1, 1)][1] < 1.0, loss
    assert (1, 191) in loss, loss
    texts = [m["data"]["text"] for m in _mavlogdump(tlog, "STATUSTEXT")]
    assert "ibvs: hello ground station" in texts
    attitude = [m["meta"]["timestamp"] for m in _mavlogdump(tlog, "ATTITUDE")]
    rate_hz = (len(attitude) - 1) / (attitude[-1] - attitude[0])
    assert 15.0 < rate_hz < 25.0, rate_hz  # [gcs_telemetry] imu_rate_hz = 20, not the onboard link's 1 kHz


@pytest.mark.parametrize("held", [1, 200])
def test_silent_tcp_connections_do_not_keep_a_companion_off_a_tcpin_link(held):
    # pymavlink's own tcpin server accepts one client at a time: one connection that never sends
    # a byte kept the companion out for good
    port = free_tcp_port()
    with running(plant_args(0, free_tcp_port(), "--mavlink", f"tcpin:127.0.0.1:{port}")) as plant:
        with squatters(port, held):
            client = open_link(f"tcp:127.0.0.1:{port}", 255, 191)
            try:
                start = time.monotonic()
                hello(client, timeout_s=8.0)
                assert time.monotonic() - start < 8.0, plant.output()
            finally:
                client.close()
