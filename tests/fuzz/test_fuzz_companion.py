"""MAVLink bytes into the companion: its FCU link (a real UDP link, in process) and the daemon's
event handling, with the control step running on whatever survives."""

import select
import socket

import numpy as np
import pytest
from hypothesis import given

from companion.config import MavlinkConfig, load_companion_config
from companion.daemon import Companion
from companion.fcu_link import BadInput, MavlinkFcuLink
from companion.setpoints import RateCommand, TorqueCommand
from ibvs_sitl.child_process import free_port
from tests.fuzz.conftest import FUZZ_EXAMPLES, examples, fuzz, memory_growth_mb
from tests.fuzz.mavlink_inputs import mavlink_bytes, packet


class _Recorder:
    """The FcuLink the daemon's handler writes to, recording setpoints (the real link reads)."""

    def __init__(self):
        self.setpoints = []

    def send_setpoint(self, time_us, command):
        self.setpoints.append(command)

    def send_request(self, request):
        pass

    def send_heartbeat(self):
        pass

    def send_status(self, text):
        pass

    def send_timesync(self, fc_time_ns):
        pass


@pytest.fixture(scope="module")
def target():
    port = free_port()
    link = MavlinkFcuLink(MavlinkConfig(url=f"udpin:127.0.0.1:{port}"))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion = Companion(load_companion_config(None, environ={})).fcu
    yield link, sender, ("127.0.0.1", port), companion
    sender.close()
    link.close()


def _events(link, sender, address, data):
    """The events of one datagram: sent, waited for, and read until the socket is empty."""
    sender.sendto(data, address)
    fd = link.link.fd
    select.select([fd], [], [], 0.5)
    events = []
    while True:
        got = link.receive(0.0)
        events += got
        if not got and not select.select([fd], [], [], 0)[0]:
            return events


@fuzz
@given(data=mavlink_bytes())
def test_any_bytes_become_events_or_counted_bad_input_and_never_a_non_finite_setpoint(target, data):
    link, sender, address, companion = target
    recorder = _Recorder()
    for event in _events(link, sender, address, data[:1400]):
        assert not isinstance(event, BadInput) or event.reason
        companion.handle(recorder, event, 0.0)
    for command in recorder.setpoints:
        values = command.rates_frd_rad_s if isinstance(command, RateCommand) else command.torque_frd_norm
        assert isinstance(command, (RateCommand, TorqueCommand)) and np.all(np.isfinite(values)) and np.isfinite(command.thrust_norm)
    assert len(companion.once.counts) <= 40


@fuzz
@given(data=packet(system=__import__("hypothesis").strategies.just(1), component=__import__("hypothesis").strategies.just(1)))
def test_well_formed_packets_from_the_fcu_itself_never_raise(target, data):
    link, sender, address, companion = target
    for event in _events(link, sender, address, data):
        companion.handle(_Recorder(), event, 0.0)


def test_memory_stays_flat_over_every_input(target):
    link, sender, address, companion = target

    def run(data):
        for event in _events(link, sender, address, data[:1400]):
            companion.handle(_Recorder(), event, 0.0)

    growth = memory_growth_mb(run, examples(mavlink_bytes()))
    print(f"companion: {growth:+.2f} MB over {FUZZ_EXAMPLES} inputs")
    assert growth < 5.0  # pymavlink's own bookkeeping grew 1.4 kB per input here
