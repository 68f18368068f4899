"""The companion's FCU link: over a serial line (a pseudo-terminal pair, the companion on its
device path through pyserial as on a real UART, a pymavlink flight controller on the other end),
and its setpoint stamps."""

import os
import sys
import time
from importlib.metadata import requires

import pytest

from ibvs_common.mavlink_io import mavutil
from tests.processes import free_tcp_port, running

pytestmark = pytest.mark.process
mav = mavutil.mavlink


class _PtyWire:
    def __init__(self, fd):
        self.fd = fd

    def write(self, data):
        os.write(self.fd, data)


def test_pyserial_is_a_declared_dependency():
    assert any(r.lower().startswith("pyserial") for r in requires("ibvs-companion"))


def test_the_companion_speaks_mavlink_over_a_serial_device():
    master, slave = os.openpty()
    device = os.ttyname(slave)
    fcu = mav.MAVLink(_PtyWire(master), srcSystem=1, srcComponent=1)
    fcu.robust_parsing = True
    os.set_blocking(master, False)
    args = [sys.executable, "-m", "companion.daemon", "--mavlink", f"{device},115200",
            "--zenoh-connect", f"tcp/127.0.0.1:{free_tcp_port()}"]
    heard = []
    with running(args) as proc:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not heard:
            fcu.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7 << 16, 3)
            time.sleep(0.2)
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            heard += [m for m in fcu.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
        output = proc.output()
    os.close(master)
    os.close(slave)
    assert heard, output
    assert heard[0].type == mav.MAV_TYPE_ONBOARD_CONTROLLER and heard[0].get_srcComponent() == 191


def test_time_boot_ms_wraps_after_49_7_days_of_fcu_uptime_instead_of_failing():
    import numpy as np

    from companion.config import MavlinkConfig
    from companion.fcu_link import MavlinkFcuLink
    from companion.setpoints import RateCommand
    from tests.processes import free_port, pymavlink_peer, wait_for

    port = free_port()
    fcu = pymavlink_peer(f"udpin:127.0.0.1:{port}", 1, 1)
    link = MavlinkFcuLink(MavlinkConfig(url=f"udpout:127.0.0.1:{port}"))
    try:
        fifty_days_us = 50 * 86400 * 1_000_000
        link.send_setpoint(fifty_days_us, RateCommand(np.array([0.1, 0.0, 0.0]), 0.4))
        msg = wait_for(fcu, "SET_ATTITUDE_TARGET", 3.0)
        assert msg.time_boot_ms == (fifty_days_us // 1000) % 2**32 and msg.body_roll_rate == np.float32(0.1)
    finally:
        link.close()
        fcu.close()


def test_a_flood_of_distinct_parameter_names_and_systems_leaves_no_state_behind():
    # pymavlink's own bookkeeping kept every PARAM_VALUE name, and the last message of every type
    # per system, for good: a peer could grow the companion without bound
    import socket
    import tracemalloc

    from companion.config import MavlinkConfig
    from companion.fcu_link import MavlinkFcuLink
    from tests.processes import free_port

    port = free_port()
    link = MavlinkFcuLink(MavlinkConfig(url=f"udpin:127.0.0.1:{port}"))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    encoders = [mav.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, 256)]
    try:
        tracemalloc.start()
        before = tracemalloc.take_snapshot()
        for k in range(20_000):
            msg = mav.MAVLink_param_value_message(f"P{k:014d}".encode(), 1.0, mav.MAV_PARAM_TYPE_REAL32, 20_000, k % 65535)
            sender.sendto(msg.pack(encoders[k % 255]), ("127.0.0.1", port))
            if k % 50 == 49:
                link.receive(0.01)
        link.receive(0.05)
        grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(before, "filename") if "pymavlink" in s.traceback[0].filename)
        tracemalloc.stop()
    finally:
        sender.close()
        link.close()
    assert all(not state.params for state in link.link.param_state.values())
    assert all(set(state.messages) <= {"MAV", "HOME"} for state in link.link.sysid_state.values())  # as created, no message kept
    assert grown < 200_000, grown  # bytes held by pymavlink after 20,000 packets
