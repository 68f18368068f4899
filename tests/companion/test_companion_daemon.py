"""ibvs-companion as a process against a pymavlink flight-controller peer and a Zenoh camera publisher.

The test plays the FCU on a real UDP socket (udpin, as a flight controller's
companion port) and the camera on a real Zenoh session; the companion cannot
tell it from sitl-plant or PX4.
"""

import json
import math
import sys
import threading
import time

import numpy as np
import pytest

from ibvs_common.image_wire import CameraInfo, Frame, encode_frame
from ibvs_common.frames import quat_enu_flu_to_ned_frd
from ibvs_common.mavlink_io import load_signing_key, mavutil
from ibvs_common.zenoh_session import open_session
from sitl_plant.render import Renderer
from tests.ibvs_common.tcp_squatters import squatters
from tests.processes import forged_signed_packet, free_port, free_tcp_port, pymavlink_peer, running

pytestmark = pytest.mark.process

mav = mavutil.mavlink


class Camera(threading.Thread):
    """Publishes rendered frames of a fixed pose at 30 Hz until stopped, stamped in the FCU's
    clock (``fc_time_us``) as a camera synchronised to the flight controller stamps them."""

    def __init__(self, session, case, position, fc_time_us=lambda: 0):
        super().__init__(daemon=True)
        self.fc_time_us = fc_time_us
        self.pub = session.declare_publisher("ibvs/camera/image")
        self.info = session.declare_publisher("ibvs/camera/info")
        cam = case.camera
        self.info_payload = CameraInfo(cam.width_px, cam.height_px, cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px).to_json()
        self.image = Renderer(case.camera, case.landmarks.array).render(np.asarray(position, float), case.goal.quat)
        self.stop = threading.Event()

    def run(self):
        seq = 0
        while not self.stop.is_set():
            self.pub.put(encode_frame(Frame(self.image, self.fc_time_us() * 1000, seq)))
            self.info.put(self.info_payload)
            seq += 1
            time.sleep(0.033)


class Fcu:
    """A minimal flight controller on MAVLink: heartbeats, attitude and IMU at 200 Hz, acks everything."""

    def __init__(self, port, signing_key=None):
        self.link = pymavlink_peer(f"udpin:127.0.0.1:{port}", 1, 1, signing_key)
        self.t_us = 0
        self.received = []

    def step(self, gyro_frd=(0.0, 0.0, 0.0), quat=None):
        self.t_us += 5000
        q = quat_enu_flu_to_ned_frd(np.array([1.0, 0, 0, 0])) if quat is None else quat
        if self.t_us % 1_000_000 == 0 or self.t_us == 5000:
            self.link.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7 << 16, 3)
        self.link.mav.attitude_quaternion_send(self.t_us // 1000, *q, 0, 0, 0)
        self.link.mav.highres_imu_send(self.t_us, 0.0, 0.0, -9.81, *gyro_frd, 0, 0, 0, 0, 0, 0, 0, 0b111111)
        end = time.monotonic() + 0.005
        while time.monotonic() < end:
            msg = self.link.recv_match(blocking=True, timeout=0.001)
            if msg is None:
                continue
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG":
                self.link.mav.command_ack_send(msg.command, 0, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def setpoints(self):
        return [m for m in self.received if m.get_type() == "SET_ATTITUDE_TARGET"]


def _stream_until_setpoints(fcu, count: int = 50, timeout_s: float = 20.0) -> None:
    """Step the scripted FCU until the companion has sent ``count`` setpoints (or the time is up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(fcu.setpoints()) < count:
        fcu.step()


@pytest.fixture
def companion_vs_peers(case1, request, tmp_path):
    mav_port, zenoh_port = free_port(), free_tcp_port()
    env = dict(getattr(request, "param", {}))
    key = None
    if "SIGNING" in env:  # both ends sign with the same key file
        key_file = tmp_path / "key"
        key_file.write_text(env.pop("SIGNING"))
        key = load_signing_key(key_file)
        env["IBVS_MAVLINK_SIGNING_KEY_FILE"] = f'"{key_file}"'
    fcu = Fcu(mav_port, key)
    with open_session("peer", listen=[f"tcp/127.0.0.1:{zenoh_port}"]) as session:
        camera = Camera(session, case1, (0.05, 0.0, 0.6), lambda: fcu.t_us)
        camera.start()
        args = [sys.executable, "-m", "companion.daemon", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
                "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}"]
        with running(args, env=env) as proc:
            yield fcu, proc, camera
        camera.stop.set()
        camera.join()
    fcu.link.close()


def test_companion_heartbeats_as_an_onboard_computer_streams_and_asks_for_offboard(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not any(m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
                                                  for m in fcu.received):
        fcu.step()
    hb = next(m for m in fcu.received if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (18, 8, 191)
    setpoints = fcu.setpoints()
    assert len(setpoints) > 200, proc.output()
    assert all(sp.type_mask == 128 for sp in setpoints)
    # stamped with the IMU sample it answers
    assert {sp.time_boot_ms for sp in setpoints} <= set(range(0, fcu.t_us // 1000 + 1, 5))
    modes = [m for m in fcu.received if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE]
    assert modes and (modes[0].param1, modes[0].param2) == (1, 6)
    # >= 1 s of stream before asking for OFFBOARD
    first_sp = fcu.received.index(setpoints[0])
    assert sum(1 for m in fcu.received[first_sp:fcu.received.index(modes[0])] if m.get_type() == "SET_ATTITUDE_TARGET") >= 200
    # displaced +x: torque about FLU y < 0, so the FRD pitch-rate setpoint is positive (thrust tilts to -x)
    assert setpoints[-1].body_pitch_rate > 0


def test_nan_gyro_and_garbage_bytes_produce_no_output_and_no_crash(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    _stream_until_setpoints(fcu)
    assert len(fcu.setpoints()) >= 50, proc.output()
    for _ in range(20):
        fcu.step(gyro_frd=(math.nan, 0.0, 0.0))
    nan_stamps = set(range(fcu.t_us // 1000 - 95, fcu.t_us // 1000 + 1, 5))
    fcu.link.write(b"\xfd\x10\x00\x00garbage" * 50)
    for _ in range(40):
        fcu.step()
    late = [sp for sp in fcu.setpoints() if sp.time_boot_ms in nan_stamps]
    assert late == []
    assert any(sp.time_boot_ms > max(nan_stamps) for sp in fcu.setpoints())
    assert all(math.isfinite(sp.thrust) and math.isfinite(sp.body_roll_rate) for sp in fcu.setpoints())
    assert proc.popen.poll() is None
    out = proc.output()
    assert "event=nan_output" in out and out.count("event=nan_output") == 1  # logged once, counted


def test_fcu_heartbeat_loss_stops_the_stream(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    _stream_until_setpoints(fcu)
    # keep sending IMU but no heartbeat for longer than fcu_timeout_s (3 s)
    fcu.t_us = fcu.t_us - fcu.t_us % 1_000_000 + 5000
    end = time.monotonic() + 4.5
    while time.monotonic() < end:
        fcu.t_us += 5000
        fcu.link.mav.attitude_quaternion_send(fcu.t_us // 1000, 1, 0, 0, 0, 0, 0, 0)
        fcu.link.mav.highres_imu_send(fcu.t_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63)
        msg = fcu.link.recv_match(blocking=True, timeout=0.005)
        if msg is not None:
            fcu.received.append(msg)
    time.sleep(0.2)
    count = len(fcu.setpoints())
    for _ in range(50):
        fcu.t_us += 5000
        fcu.link.mav.highres_imu_send(fcu.t_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 63)
        msg = fcu.link.recv_match(blocking=True, timeout=0.005)
        if msg is not None:
            fcu.received.append(msg)
    assert len(fcu.setpoints()) == count
    out = proc.output()
    # WAIT_FCU; or LANDING, if the features (stamped in the FCU clock this test moves) went stale
    # first: a heartbeat loss does not leave LANDING (it never restarts a flight it was landing)
    assert "to=WAIT_FCU" in out or ("to=LANDING" in out and "to=WAIT_FCU" not in out.split("to=LANDING")[1])


@pytest.mark.parametrize("companion_vs_peers", [{"IBVS_CAMERA_SOURCE": '"topic"', "IBVS_CAMERA_FX_PX": "50.0"}], indirect=True)
def test_intrinsics_from_the_camera_info_topic_replace_the_config(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    _stream_until_setpoints(fcu)
    assert len(fcu.setpoints()) >= 50, proc.output()
    # with fx = 50 px the features would be 2.7x too large; from the topic (133 px) the torque is
    # the same small correction as with the right config: pitch-rate setpoint well below 1 rad/s
    assert 0 < fcu.setpoints()[-1].body_pitch_rate < 1.0


@pytest.mark.parametrize("companion_vs_peers", [{"SIGNING": "a shared passphrase"}], indirect=True)
def test_signed_link_both_ways(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    _stream_until_setpoints(fcu)
    assert len(fcu.setpoints()) >= 50, proc.output()  # the FCU link drops unsigned input
    assert fcu.link.mav.signing.goodsig_count > 50 and fcu.link.mav.signing.badsig_count == 0
    fcu.link.write(forged_signed_packet(1, 1))  # as from the FCU's own stream, timestamp 2^48-1
    before = len(fcu.setpoints())
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and len(fcu.setpoints()) < before + 50:
        fcu.step()
    assert len(fcu.setpoints()) >= before + 50, proc.output()  # the companion still hears its FCU
    assert "bad_signature" in proc.output()


def test_an_imu_rate_beyond_any_gyros_range_is_refused_counted_and_sends_nothing(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers
    _stream_until_setpoints(fcu)
    assert len(fcu.setpoints()) >= 50, proc.output()
    for _ in range(20):
        fcu.step(gyro_frd=(1.5e38, 0.0, 0.0))
    wild = set(range(fcu.t_us // 1000 - 95, fcu.t_us // 1000 + 1, 5))
    for _ in range(20):
        fcu.step()
    assert [sp for sp in fcu.setpoints() if sp.time_boot_ms in wild] == []
    assert all(abs(sp.body_roll_rate) < 1e3 for sp in fcu.setpoints())
    out = proc.output()
    assert out.count("HIGHRES_IMU out of range") == 1 and proc.popen.poll() is None  # logged once, counted


@pytest.mark.parametrize("companion_vs_peers", [{"IBVS_CLOCK_CONTROL_RATE_HZ": "100.0"}], indirect=True)
def test_a_control_rate_below_the_imu_rate_answers_every_other_sample_and_asks_the_streams_at_it(companion_vs_peers):
    fcu, proc, _ = companion_vs_peers  # the FCU streams at 200 Hz
    _stream_until_setpoints(fcu, 100)
    stamps = [sp.time_boot_ms for sp in fcu.setpoints()]
    assert len(stamps) >= 100, proc.output()
    assert set(np.diff(stamps).tolist()) == {10}
    asks = {(int(m.param1), int(m.param2)) for m in fcu.received
            if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert asks == {(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 10000), (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 10000)}


def test_a_zenoh_close_that_hangs_is_given_up_after_its_timeout():
    """On docker stop the daemon has 5 s: a session closing towards a peer container that vanished
    waited for that link's timeout, past the grace period, and the stop line was never logged."""
    from companion.daemon import close_within

    released = threading.Event()
    started = time.monotonic()
    assert close_within(released.wait, 0.3) is False
    assert 0.3 <= time.monotonic() - started < 1.0
    released.set()
    assert close_within(lambda: None, 0.3) is True


def test_features_put_on_a_session_closed_under_the_camera_thread_is_counted_not_raised():
    """On the way out the session closes while the camera thread may still be in a callback; its
    put must not end in a traceback from zenoh's callback handler (CI's batch logged one)."""
    from companion.config import load_companion_config
    from companion.daemon import Companion

    companion = Companion(load_companion_config(None, environ={}))
    session = open_session("peer", [f"tcp/127.0.0.1:{free_tcp_port()}"], [])
    companion.features_pub = session.declare_publisher("test/features")
    session.close()
    companion._publish_features({"stamp_ns": 1, "rejected": "missing landmark"})
    companion._publish_features({"stamp_ns": 2, "rejected": "missing landmark"})
    assert companion.once.counts["features_not_published"] == 2


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.process
def test_a_flood_of_valid_4096_px_frames_keeps_the_companions_memory_bounded():
    # the frames piled up in Zenoh's callback queue while each one was measured: 1.06 GB, then LAND
    import sys

    import numpy as np

    from ibvs_common.camera_stream import CameraStream
    from ibvs_common.zenoh_session import open_session
    from tests.processes import Process, free_port, free_tcp_port

    zenoh_port = free_tcp_port()
    stream = CameraStream.of_namespace("ibvs", "raw")
    frame = np.full((4096, 4096), 60, np.uint8)
    frame[1000:1100, 1000:1100] = 255
    with open_session("peer", listen=[f"tcp/127.0.0.1:{zenoh_port}"]) as session:
        pub = session.declare_publisher(stream.image)
        companion = Process([sys.executable, "-m", "companion.daemon", "--mavlink", f"udpout:127.0.0.1:{free_port()}",
                             "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}"])
        try:
            time.sleep(3.0)
            peak, end = 0.0, time.monotonic() + 10.0
            k = 0
            while time.monotonic() < end:
                pub.put(stream.encode(frame, k * 33_000_000, k))
                k += 1
                peak = max(peak, _rss_mb(companion.popen.pid))
            assert companion.popen.poll() is None, companion.output()
        finally:
            companion.stop()
    print(f"{k} frames of 16 MB in 10 s; companion peak RSS {peak:.0f} MB")
    assert peak < 600, peak  # 438 MB here (an idle companion ~150 MB, two frames waiting, the detector's images); 1003 MB before


def test_a_silent_tcp_connection_does_not_keep_the_flight_controller_off_a_tcpin_companion():
    port, zenoh_port = free_tcp_port(), free_tcp_port()
    with open_session("peer", listen=[f"tcp/127.0.0.1:{zenoh_port}"]):
        args = [sys.executable, "-m", "companion.daemon", "--mavlink", f"tcpin:127.0.0.1:{port}",
                "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}"]
        with running(args) as proc, squatters(port, 1):
            fcu = pymavlink_peer(f"tcp:127.0.0.1:{port}", 1, 1)
            try:
                deadline, heartbeat = time.monotonic() + 8.0, None
                while time.monotonic() < deadline and heartbeat is None:
                    fcu.mav.heartbeat_send(2, 12, 0, 0, 0)
                    heartbeat = fcu.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
                assert heartbeat is not None, proc.output()
                assert heartbeat.get_srcComponent() == 191
            finally:
                fcu.close()


def test_frames_1_s_behind_the_fcus_clock_are_logged_once_with_the_offset_and_the_status_shows_their_age(case1, tmp_path):
    # the FC's clock runs 1 s ahead of the camera's stamps: the companion must not wait in silence
    mav_port, zenoh_port = free_port(), free_tcp_port()
    status_file = tmp_path / "status.json"
    fcu = Fcu(mav_port)
    with open_session("peer", listen=[f"tcp/127.0.0.1:{zenoh_port}"]) as session:
        camera = Camera(session, case1, (0.05, 0.0, 0.6), lambda: max(0, fcu.t_us - 1_000_000))
        camera.start()
        args = [sys.executable, "-m", "companion.daemon", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
                "--zenoh-connect", f"tcp/127.0.0.1:{zenoh_port}", "--status-file", str(status_file)]
        status = {}
        with running(args) as proc:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                fcu.step()
                if fcu.t_us % 250_000 == 0 and status_file.exists():
                    status = json.loads(status_file.read_text())
                    if fcu.t_us > 4_000_000 and isinstance(status.get("frame_age_ms"), float):
                        break
        camera.stop.set()
        camera.join()
    fcu.link.close()
    log = proc.output()
    assert log.count("event=frame_from_the_past") == 1, log[-3000:]
    assert "ms behind the FC's clock on arrival" in log
    assert status["state"] == "WAIT_FEATURES" and 950 <= status["frame_age_ms"] <= 1100, status
    assert fcu.setpoints() == []  # it never took the stale view for a fresh one
