"""The companion over a serial line: a pseudo-terminal pair, the companion on its device path
(pyserial, as on a real UART), a pymavlink flight controller on the other end."""

import os
import sys
import time
from importlib.metadata import requires

import pytest

from companion.mavlink_io import mavutil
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
