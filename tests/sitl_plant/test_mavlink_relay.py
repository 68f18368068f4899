"""The plant's relay of a flight controller's companion link with the samples from the plant (the
PX4 path), over real UDP sockets: a companion that stops answering is waited for no longer, still
gets its samples, and is waited for again once it answers one."""

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from sitl_plant.mavlink_relay import MavlinkRelay  # noqa: E402
from tests.processes import free_port  # noqa: E402

mav = mavutil.mavlink


def _imu(t_ms: int):
    return [("highres_imu_send", (t_ms * 1000, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 20.0, 0x3F))]


def _received(link, kind: str, tries: int = 50, poll=None):
    for _ in range(tries):
        if poll is not None:
            poll.poll()  # the relay forwards what has arrived
        msg = link.recv_match(type=kind, blocking=True, timeout=0.1)
        if msg is not None:
            return msg
    return None


def test_a_silent_companion_still_gets_its_samples_and_is_waited_for_again_when_it_answers():
    fc_port, companion_port = free_port(), free_port()
    companion = mavutil.mavlink_connection(f"udpin:127.0.0.1:{companion_port}", source_system=1, source_component=191)
    relay = MavlinkRelay(f"udpin:127.0.0.1:{fc_port}", f"udpout:127.0.0.1:{companion_port}", timeout_s=0.2,
                         samples_from_plant=True)
    fc = mavutil.mavlink_connection(f"udpout:127.0.0.1:{fc_port}", source_system=1, source_component=1)
    try:
        fc.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_STANDBY)
        assert _received(companion, "HEARTBEAT", poll=relay) is not None  # relayed
        companion.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_HIGHRES_IMU,
                                        4000, 0, 0, 0, 0, 0)
        assert _received(companion, "COMMAND_ACK", poll=relay).result == mav.MAV_RESULT_ACCEPTED  # the plant's streams
        assert relay.streams_asked
        relay.give_sample(4, _imu(4))
        relay.hold()  # no answer within 0.2 s: not waited for
        assert relay.free
        relay.give_sample(8, _imu(8))
        stamps = [_received(companion, "HIGHRES_IMU").time_usec for _ in range(2)]
        assert stamps == [4000, 8000]  # the sample of 8 ms too, though nobody waits for its answer
        companion.mav.set_attitude_target_send(8, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)
        assert _received(fc, "SET_ATTITUDE_TARGET", poll=relay) is not None
        assert not relay.free  # it answered: waited for again
    finally:
        for link in (companion, fc):
            link.close()
        relay.close()
