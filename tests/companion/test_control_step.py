"""The control step and the daemon's logic above the FCU link, without MAVLink, Zenoh or processes.

The daemon's :class:`~companion.fcu_shell.FcuShell` is driven here through an in-memory link that
records what it would send; the MAVLink link itself is tested against real pymavlink peers in
``test_companion_daemon.py``.
"""

import dataclasses
import logging

import numpy as np
import pytest

from companion.config import load_companion_config
from companion.control_step import ControlStep, ImuSample
from companion.fcu_shell import FcuShell
from companion.feature_store import FeatureStore
from companion.fcu_link import Attitude, BadInput, CommandAck, Heartbeat
from ibvs_common.frames import quat_from_euler
from companion.setpoints import RateCommand, TorqueCommand
from companion.supervisor import Output, Request, State
from companion.vision import PointMeasurement, Rejected
from ibvs_common.logs import OnceLog
from ibvs_sitl.run_configs import companion_config_for

LEVEL = quat_from_euler(0.0, 0.0, 0.0)
REST_ACCEL = np.array([0.0, 0.0, 9.81])


def Companion(config):
    """The daemon's FCU shell with a feature store of its own."""
    once = OnceLog(logging.getLogger("ibvs_companion"))
    return FcuShell(config, FeatureStore(once), once)


def _imu(time_us, gyro=(0.0, 0.0, 0.0)):
    return ImuSample(time_us, np.array(gyro, dtype=float), REST_ACCEL)


@pytest.fixture
def config(case1):
    return companion_config_for(case1)


@pytest.fixture
def goal_points(case1):
    return case1.camera.normalized(case1.landmarks.array, np.array(case1.goal.position_m), case1.goal.quat)


def _streaming(config, points, until_us=1_500_000):
    """A step fed one valid frame at t = 0 and heartbeats, stepped at 1 kHz up to ``until_us``."""
    step = ControlStep(config)
    step.on_heartbeat(0.0, None, None)
    results = [step.step(_imu(t), LEVEL, PointMeasurement(points, t * 1000), False, 1 + t // 33_000)
               for t in range(0, until_us, 1000)]
    return step, results


def test_at_the_goal_the_step_streams_hover_thrust_and_no_torque(config, goal_points):
    step, results = _streaming(config, goal_points, 200_000)
    command = results[-1].command
    assert results[-1].output is Output.CONTROL and isinstance(command, RateCommand)
    assert command.thrust_norm == pytest.approx(0.9 * 9.81 / config.output.thrust_max_n, rel=1e-6)
    np.testing.assert_allclose(command.rates_frd_rad_s, 0.0, atol=1e-9)  # gyro 0, torque 0 -> rates 0


def test_start_up_streams_then_asks_offboard_once_then_arms_after_the_ack(config, goal_points):
    step, results = _streaming(config, goal_points)
    requests = [(i, r.requests) for i, r in enumerate(results) if r.requests]
    assert requests[0] == (1200, (Request.OFFBOARD,))  # after stream_before_offboard_s = 1.2 s of stream
    assert all(r == (Request.OFFBOARD,) for _, r in requests)  # retried every retry_s until answered
    step.on_ack(Request.OFFBOARD, True)
    step.on_heartbeat(1.5, True, None)
    assert step.step(_imu(1_500_000), LEVEL, None, False, 999).requests == (Request.ARM,)


def test_a_displaced_vehicle_is_commanded_to_pitch_back(config, case1):
    # the vehicle 0.2 m forward (+x) of the goal: the step must pitch toward -x (FLU torque y < 0)
    ahead = case1.camera.normalized(case1.landmarks.array, np.array(case1.goal.position_m) + [0.2, 0, 0], case1.goal.quat)
    torque_config = dataclasses.replace(config, output=dataclasses.replace(config.output, mode="torque"))
    _, results = _streaming(torque_config, ahead, 50_000)
    command = results[-1].command
    assert isinstance(command, TorqueCommand)
    assert command.torque_frd_norm[1] > 0  # FRD pitch torque +, i.e. FLU y torque -


def test_features_are_computed_once_per_new_frame(config, goal_points):
    step, results = _streaming(config, goal_points, 100_000)
    new = [r.new_features for r in results if r.new_features is not None]
    assert len(new) == 4  # versions 1..4 in 100 ms of 33 ms frames
    np.testing.assert_allclose(new[0].s, np.array(config.target.s_star), atol=1e-9)


def test_feature_age_comes_from_the_frame_stamp_not_from_when_it_was_seen(config, goal_points):
    step = ControlStep(config)
    step.on_heartbeat(0.0, None, None)
    for t in range(0, 1_000_000, 1000):  # streaming on fresh frames
        step.step(_imu(t), LEVEL, PointMeasurement(goal_points, t * 1000), False, t // 1000 + 1)
    # a frame exposed 0.3 s ago arrives now: older than stale_hold_s (0.2 s) -> hold, not control
    old = PointMeasurement(goal_points, 700_000 * 1000)
    assert step.step(_imu(1_000_000), LEVEL, old, False, 5000).output is Output.HOLD
    receipt = dataclasses.replace(config, clock=dataclasses.replace(config.clock, frame_stamps="receipt"))
    step = ControlStep(receipt)
    step.on_heartbeat(0.0, None, None)
    for t in range(0, 1_000_000, 1000):
        step.step(_imu(t), LEVEL, PointMeasurement(goal_points, t * 1000), False, t // 1000 + 1)
    assert step.step(_imu(1_000_000), LEVEL, old, False, 5000).output is Output.CONTROL


def test_a_rejected_frame_holds_level_at_hover_thrust(config, goal_points):
    step, _ = _streaming(config, goal_points, 100_000)
    result = step.step(_imu(100_000, gyro=(0.1, 0.0, 0.0)), LEVEL, None, True, 4)
    assert result.output is Output.HOLD
    assert result.command.thrust_norm == pytest.approx(0.9 * 9.81 / config.output.thrust_max_n, rel=1e-6)


def test_nan_gyro_sends_nothing_and_says_why(config, goal_points):
    step, _ = _streaming(config, goal_points, 100_000)
    result = step.step(_imu(100_000, gyro=(np.nan, 0.0, 0.0)), LEVEL, None, False, 4)
    assert result.command is None and result.problem[0] == "nan_output"


def test_degenerate_points_are_rejected_and_hold(config):
    collinear = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    step = ControlStep(config)
    step.on_heartbeat(0.0, None, None)
    result = step.step(_imu(0), LEVEL, PointMeasurement(collinear, 0), False, 1)
    assert result.problem[0] == "degenerate_points" and result.command is None


def test_a_clock_jump_back_restarts_the_start_up(config, goal_points):
    step, _ = _streaming(config, goal_points)
    step.on_ack(Request.OFFBOARD, True)
    step.on_heartbeat(1.5, True, None)
    step.on_ack(Request.ARM, True)
    step.on_heartbeat(1.5, True, True)
    assert step.state is State.ACTIVE
    step.step(_imu(0), LEVEL, None, False, 999)  # the FC rebooted: its clock starts again
    assert step.state is State.WAIT_FEATURES


class MemoryLink:
    """An in-memory FcuLink: records what the daemon would send."""

    def __init__(self):
        self.setpoints, self.requests, self.statuses, self.heartbeats = [], [], [], 0

    def send_setpoint(self, time_us, command):
        self.setpoints.append((time_us, command))

    def send_request(self, request):
        self.requests.append(request)

    def send_heartbeat(self):
        self.heartbeats += 1

    def send_status(self, text):
        self.statuses.append(text)

    def send_timesync(self, fc_time_ns):
        pass

    def receive(self, timeout_s):
        return []

    def reopen(self):
        self.reopened = getattr(self, "reopened", 0) + 1

    def close(self):
        pass


def test_the_daemon_logic_flies_the_start_up_and_stamps_setpoints_with_the_imu_time(config, goal_points):
    companion, link = Companion(config), MemoryLink()
    companion.handle(link, Heartbeat(), 0.0)
    companion.handle(link, Attitude(LEVEL), 0.0)
    companion.handle(link, BadInput("bad CRC"), 0.0)
    for t in range(0, 1_300_000, 1000):
        if t % 33_000 == 0:
            companion.store.put(PointMeasurement(goal_points, t * 1000))
        companion.handle(link, _imu(t), 0.0)
    assert link.setpoints[0][0] == 0 and link.setpoints[-1][0] == 1_299_000  # one per IMU sample, its stamp
    assert len(link.setpoints) == 1300
    assert link.requests == [Request.STREAMS, Request.OFFBOARD]  # streams asked on the first heartbeat
    companion.handle(link, CommandAck(Request.OFFBOARD, True, 0), 0.0)
    companion.handle(link, _imu(1_300_000), 0.0)
    companion.handle(link, Heartbeat("px4", offboard=True, armed=False), 0.0)
    companion.handle(link, _imu(1_301_000), 0.0)
    assert link.requests == [Request.STREAMS, Request.OFFBOARD, Request.HEARTBEAT, Request.ARM]
    assert any("STREAMING" in s for s in link.statuses) and companion.once.counts["bad_fcu_input_bad_CRC"] == 1


def test_the_daemon_lands_on_stop_only_when_flying(config, goal_points):
    idle, link = Companion(config), MemoryLink()
    idle.shutdown(link)
    assert link.requests == []
    flying, link = Companion(config), MemoryLink()
    flying.handle(link, Heartbeat(), 0.0)
    flying.handle(link, Attitude(LEVEL), 0.0)
    flying.store.put(PointMeasurement(goal_points, 0))
    flying.handle(link, _imu(0), 0.0)
    flying.shutdown(link)
    assert link.requests == [Request.STREAMS, Request.LAND]


def test_rejected_frames_are_counted_and_logged_once(config, caplog):
    companion = Companion(config)
    for k in range(5):
        companion.store.put(Rejected("missing landmark: 3 blobs, expected 4", k))
    assert companion.store.last_rejected and companion.once.counts["frame_missing_landmark"] == 5
    assert sum("frame_rejected" in r.message for r in caplog.records) == 1


def test_the_heartbeat_timeout_stops_streaming_then_the_link_is_reopened_while_silent(config, goal_points):
    companion, link = Companion(config), MemoryLink()
    companion.handle(link, Heartbeat(), 0.0)
    timeout = config.failsafe.fcu_timeout_s
    companion.tick(link, timeout + 0.1)  # silent for a timeout: stop streaming, reopen (a new address, maybe)
    assert companion.step.state is State.WAIT_FCU and link.reopened == 1
    companion.tick(link, timeout + 0.5)
    assert link.reopened == 1
    companion.tick(link, 2 * timeout + 0.2)  # and again every timeout while it stays silent
    assert link.reopened == 2


def test_the_config_the_harness_writes_is_what_the_daemon_loads(tmp_path, config):
    from ibvs_common.tomlconfig import to_toml

    path = tmp_path / "companion.toml"
    path.write_text(to_toml(config))
    assert load_companion_config(path, environ={}) == config


def test_status_file_says_healthy_while_fresh_and_unhealthy_when_stale(tmp_path, monkeypatch):
    from ibvs_common.health import StatusFile, main as health

    path = tmp_path / "status.json"
    assert health([str(path)]) == 1  # no file yet
    StatusFile(path, "ibvs-companion").update(state="ACTIVE")
    assert health([str(path), "--max-age", "5"]) == 0
    import time as clock

    later = clock.time() + 10
    monkeypatch.setattr("ibvs_common.health.time.time", lambda: later)
    assert health([str(path), "--max-age", "5"]) == 1


def test_lockstep_waits_for_an_announced_frame_that_never_comes_once_not_at_every_step(config, goal_points):
    from companion.fcu_link import FrameAnnounced

    config = dataclasses.replace(config, clock=dataclasses.replace(config.clock, lockstep=True, frame_wait_s=0.05))
    companion, link = Companion(config), MemoryLink()
    companion.handle(link, Heartbeat(), 0.0)
    companion.handle(link, Attitude(LEVEL), 0.0)
    companion.store.put(PointMeasurement(goal_points, 0))
    companion.handle(link, _imu(0), 0.0)
    companion.handle(link, FrameAnnounced(33_000), 0.0)  # announced, then lost on the way
    waited = []
    original = companion.store.wait_processed
    companion.store.wait_processed = lambda stamp_ns, timeout_s: waited.append(stamp_ns) or original(stamp_ns, timeout_s)
    for t in range(33_000, 66_000, 1000):
        companion.handle(link, _imu(t), 0.0)
    assert waited == [33_000_000]  # once, then on without it (before: at each of the 33 steps)
    assert len(link.setpoints) == 34 and companion.once.counts["frame_wait_timeout"] == 1


def test_frames_stamped_1_s_behind_the_fcus_clock_keep_it_waiting_and_say_so_with_the_offset(config, goal_points):
    # a camera on another clock: each frame is 1 s old on arrival, so never fresh; the step must say
    # why it waits (with the offset), and its age is the one the state machine judges by
    step = ControlStep(config)
    step.on_heartbeat(0.0, None, None)
    problems = set()
    for t in range(1_000_000, 3_000_000, 1000):
        result = step.step(_imu(t), LEVEL, PointMeasurement(goal_points, (t - 1_000_000) * 1000), False, 1 + t // 33_000)
        problems.add(result.problem)
    assert step.state is State.WAIT_FEATURES
    (key, reason), = problems - {None}
    assert key == "frame_from_the_past" and "1000 ms behind the FC's clock" in reason
    assert step.feature_age_s == pytest.approx(1.0, abs=0.034)  # one image period at most on top


def test_frames_on_time_raise_no_clock_problem(config, goal_points):
    _, results = _streaming(config, goal_points)
    assert {r.problem for r in results if r.problem and r.problem[0].startswith("frame_from")} == set()


def test_a_frame_stamped_ahead_of_the_fcus_clock_is_refused_not_fresh_for_good(config, goal_points):
    # its age (IMU time - stamp) would be negative: it would count as fresh whatever happened after
    step, _ = _streaming(config, goal_points, 300_000)
    future = PointMeasurement(goal_points, 10_000_000 * 1000)  # t = 10 s, the FC at 0.3 s
    result = step.step(_imu(300_000), LEVEL, future, False, 999)
    assert result.problem[0] == "frame_from_the_future" and result.output is Output.HOLD
    for t in range(301_000, 2_600_000, 1000):  # no valid frame after: stale, so LAND, as without it
        result = step.step(_imu(t), LEVEL, future, False, 999)
    assert step.state is State.LANDING
