"""Per-call cost of the 1 kHz core (run: ``pytest benchmarks --benchmark-enable``).

The control loop has 1000 us per step; these measure the pieces it calls.
"""

import numpy as np
import pytest

from companion.controller import VirtualSpringGains, virtual_spring_control
from companion.jacobian import body_jacobian
from companion.moments import Moments, features_from_moments, interaction_from_moments
from ibvs_common.frames import gravity_direction, quat_from_euler
from sitl_plant.mixer import Mixer
from sitl_plant.rigid_body import RigidBodyParams, RigidBodyState, step

POINTS = np.array([[0.10, 0.07], [-0.05, 0.11], [-0.12, -0.04], [0.08, -0.09]])
GAINS = VirtualSpringGains(mass_kg=0.9)


@pytest.fixture
def view():
    m = Moments.from_points(POINTS)
    s = features_from_moments(m, 1.0, 0.2374)
    P = body_jacobian(interaction_from_moments(m, 1.0, 0.2374))
    return s, P


def test_features_and_jacobian_per_frame(benchmark):
    def frame():
        m = Moments.from_points(POINTS)
        return features_from_moments(m, 1.0, 0.2374), body_jacobian(interaction_from_moments(m, 1.0, 0.2374))

    benchmark(frame)


def test_controller_step(benchmark, view):
    s, P = view
    y = gravity_direction(quat_from_euler(0.1, -0.05, 0.3))
    benchmark(virtual_spring_control, s, P, s * 0.9, y, np.array([0.1, 0.2, -0.1]), GAINS)


def test_plant_step_with_mixer(benchmark):
    state = RigidBodyState.at_rest((0, 0, 1.0), quat_from_euler(0.1, 0.0, 0.2))
    params, mixer = RigidBodyParams(), Mixer()

    def one():
        thrust, torque, _ = mixer.realise(8.8, np.array([0.01, -0.02, 0.001]))
        return step(state, params, thrust, torque, 1e-3)

    benchmark(one)


class _Sink:
    def write(self, buf):
        pass


def _imu_frame() -> bytes:
    from ibvs_common.mavlink_io import mavutil

    packer = mavutil.mavlink.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    return bytes(packer.highres_imu_encode(1_000_000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 1013.25, 0, 0, 20.0, 63).pack(packer))


@pytest.mark.parametrize("reader", ["fastpath", "pymavlink"])
def test_reading_a_highres_imu_packet(benchmark, reader):
    """The lockstep exchange's largest message, read by the fast path and by pymavlink's parser."""
    from ibvs_common import mavlink_fastpath
    from ibvs_common.mavlink_io import mavutil

    frame = _imu_frame()
    parser = mavutil.mavlink.MAVLink(None)
    read = mavlink_fastpath.decode_frame if reader == "fastpath" else parser.parse_char
    assert read(frame).get_type() == "HIGHRES_IMU"
    benchmark(read, frame)


@pytest.mark.parametrize("writer", ["fastpath", "pymavlink"])
def test_sending_a_set_attitude_target(benchmark, writer):
    from ibvs_common import mavlink_fastpath
    from ibvs_common.mavlink_io import mavutil

    class Link:
        mav = mavutil.mavlink.MAVLink(_Sink(), srcSystem=245, srcComponent=190)
        write = _Sink().write

    args = (1000, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.05, 0.41)
    if writer == "fastpath":
        benchmark(mavlink_fastpath.send, Link, mavutil.mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, *args)
    else:
        benchmark(Link.mav.set_attitude_target_send, *args)
