"""MAVLink bytes and parameter sets into the plant's MAVLink side (a real UDP link, in process)."""

import math
import socket

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ibvs_common.mavlink_io import mavutil
from ibvs_sitl.child_process import free_port
from sitl_plant.config import load_plant_config
from sitl_plant.mavlink_server import PARAMS, MavlinkServer
from sitl_plant.plant import Plant
from tests.fuzz.conftest import FUZZ_EXAMPLES, examples, fuzz, memory_growth_mb
from tests.fuzz.mavlink_inputs import mavlink_bytes, packet

mav = mavutil.mavlink


@pytest.fixture(scope="module")
def target():
    port = free_port()
    plant = Plant(load_plant_config(None))
    server = MavlinkServer((f"udpin:127.0.0.1:{port}",), plant)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield plant, server, sender, ("127.0.0.1", port)
    sender.close()
    server.close()


def _deliver(server, sender, address, data: bytes) -> int:
    sender.sendto(data, address)
    read = 0
    for _ in range(50):  # loopback delivery is immediate, but not synchronous
        read += server.poll()
        if read:
            break
    return read


def _finite(plant) -> bool:
    s = plant.state
    return all(np.all(np.isfinite(v)) for v in (s.position_m, s.velocity_m_s, s.quat, s.omega_rad_s))


@fuzz
@given(data=mavlink_bytes())
def test_any_bytes_leave_the_plant_stepping_with_a_finite_state_and_every_rejection_counted(target, data):
    plant, server, sender, address = target
    before = server.rejected.total()
    if _deliver(server, sender, address, data[:1400]) == 0:
        assert server.rejected.total() == before  # nothing parsed, nothing to count
    for _ in range(3):
        plant.advance()
        server.send_step()
    assert _finite(plant)
    assert len(server.rejected.counts) <= 40  # reasons are counted by kind, never by value: the log stays bounded
    assert all(math.isfinite(getattr(plant.fc.params, p.field) if p.index is None else getattr(plant.fc.params, p.field)[p.index])
               for p in PARAMS if p.section == "fc")


@fuzz
@given(index=st.integers(0, len(PARAMS) - 1), value=st.floats(allow_nan=True, allow_infinity=True, width=32),
       name_noise=st.booleans())
def test_any_param_set_keeps_every_parameter_within_its_bounds(target, index, value, name_noise):
    plant, server, sender, address = target
    param = PARAMS[index]
    encoder = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    name = (param.name + "X") if name_noise else param.name
    msg = mav.MAVLink_param_set_message(1, 1, name.encode()[:16], value, mav.MAV_PARAM_TYPE_REAL32)
    _deliver(server, sender, address, msg.pack(encoder))
    for p in PARAMS:
        section = plant.fc.params if p.section == "fc" else None
        if section is None:
            continue
        current = getattr(section, p.field) if p.index is None else getattr(section, p.field)[p.index]
        assert math.isfinite(current) and p.low <= current <= p.high, (p.name, current)


@fuzz
@given(data=st.lists(packet(system=st.just(255), component=st.just(190)), min_size=1, max_size=8))
def test_well_formed_hostile_packets_never_make_the_fc_command_non_finite(target, data):
    plant, server, sender, address = target
    for one in data:
        _deliver(server, sender, address, one)
    thrust, torque = plant.fc.update(plant.time_s, plant.state.quat, plant.imu_sample.gyro_rad_s, plant.state.velocity_m_s,
                                     plant.step_s)
    assert math.isfinite(thrust) and np.all(np.isfinite(torque))


def test_memory_stays_flat_over_every_input(target):
    plant, server, sender, address = target

    def run(data):
        _deliver(server, sender, address, data[:1400])
        plant.advance()
        server.send_step()

    growth = memory_growth_mb(run, examples(mavlink_bytes()))
    print(f"plant: {growth:+.2f} MB over {FUZZ_EXAMPLES} inputs")
    assert growth < 5.0
