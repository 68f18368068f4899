"""Fault injection on the two-process SITL: camera stall, SIGTERM mid-flight, flight-controller restart."""

import pytest
import signal
import time

import numpy as np

from ibvs_common.mavlink_io import mavutil
from tests.processes import Process, hello, wait_for
from tests.sitl_run import errors_after_release, sitl

pytestmark = pytest.mark.process

mav = mavutil.mavlink
AUTO_LAND = (4 << 16) | (6 << 24)
OFFBOARD = 6 << 16


def _status_count(log: str, key: str) -> int:
    lines = [line for line in log.splitlines() if "event=status" in line]
    fields = dict(item.split("=", 1) for item in lines[-1].split() if "=" in item)
    return int(fields.get(key, 0))


def test_one_second_camera_stall_holds_level_then_recovers_and_converges():
    with sitl() as run:
        run.wait_sim_time(1.5)
        t0 = run.release_time()
        run.wait_sim_time(t0 + 8.0)
        gcs = run.observer()
        hello(gcs)
        gcs.mav.param_set_send(1, 1, b"SIM_CAM_STALL_S", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        wait_for(gcs, "STATUSTEXT", 5.0, lambda m: "camera stalled" in m.text)
        run.wait_sim_time(t0 + 24.0)
        t, err, yaw_err, _ = errors_after_release(run)
        run.companion.stop()
        log = run.companion.output()
    assert "features stale" not in log  # 1 s < stale_land_s: no LAND
    held = _status_count(log, "output_hold")
    assert 700 <= held <= 900, held  # 1 s stall - 0.2 s before holding, at 1 kHz
    assert err[t >= 22.0].max() <= 0.05
    assert np.abs(yaw_err[t >= 22.0]).max() <= 0.02


def test_sigterm_mid_flight_requests_land_and_exits_cleanly_within_2s():
    with sitl() as run:
        run.wait_sim_time(1.5)
        run.wait_sim_time(run.release_time() + 5.0)
        gcs = run.observer()
        hello(gcs)
        run.companion.popen.send_signal(signal.SIGTERM)
        started = time.monotonic()
        code = run.companion.popen.wait(5.0)
        elapsed = time.monotonic() - started
        wait_for(gcs, "HEARTBEAT", 5.0, lambda m: m.custom_mode == AUTO_LAND)
        log = run.companion.output()
    assert code == 0 and elapsed < 2.0, (code, elapsed)
    assert "event=request what=land" in log and "event=stop exit_code=0" in log


def test_flight_controller_restart_is_reconnected():
    with sitl() as run:
        run.wait_sim_time(1.5)
        run.wait_sim_time(run.release_time() + 3.0)
        run.plant.stop()
        time.sleep(4.0)  # longer than fcu_timeout_s: the companion must notice the loss
        restarted = Process(run.plant_args)
        try:
            gcs = run.observer()
            hello(gcs, 20.0)
            wait_for(gcs, "HEARTBEAT", 30.0, lambda m: m.custom_mode == OFFBOARD and m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            log = run.companion.output()
        finally:
            restarted.stop()
    assert "to=WAIT_FCU" in log and log.count("to=ACTIVE") == 2, log[-3000:]


def test_a_link_that_turns_slow_in_flight_holds_level_then_lands_instead_of_hanging_off_the_goal():
    # 30 ms each way between companion and flight controller from 3 s after the release (realtime
    # clock: a late setpoint steers a vehicle that has moved on): the loop latency, measured with
    # TIMESYNC in the FC's clock, is above the 40 ms bound, so the companion holds level and after
    # 2 s requests LAND
    from tests.processes import DelayProxy
    from tests.sitl_run import companion_command

    with sitl(plant_extra=("--clock", "realtime"), start_companion=False) as run:
        with DelayProxy(run.mavlink_port, 0.0) as proxy:
            companion = Process(companion_command(proxy.port, run.zenoh_port))
            try:
                run.companion = companion
                deadline = time.monotonic() + 60.0
                while run.truth.release_time_s() is None and time.monotonic() < deadline:
                    time.sleep(0.1)
                run.wait_sim_time(run.release_time() + 3.0)
                proxy.delay_s = 0.030
                gcs = run.observer()
                hello(gcs)
                wait_for(gcs, "HEARTBEAT", 20.0, lambda m: m.get_srcSystem() == 1 and m.custom_mode == AUTO_LAND)
            finally:
                companion.stop()
            log = companion.output()
    assert 'event=loop_latency' in log and 'action="hold, then LAND if it lasts"' in log, log[-3000:]
    assert "loop latency above 0.04 s for 2 s: LAND" in log


def test_lockstep_over_a_link_losing_one_packet_in_a_hundred_flies_case1_to_convergence():
    # before: every lost IMU sample or setpoint cost the 1 s lockstep timeout (6.8 sim s in 120 s
    # wall, then real-time pacing); now the plant sends an unanswered step's IMU sample again after
    # 10 ms and the companion answers a repeated sample with the setpoint it computed for it
    from tests.processes import DelayProxy
    from tests.sitl_run import companion_command

    with sitl(start_companion=False) as run:
        with DelayProxy(run.mavlink_port, 0.0, loss=0.01) as proxy:
            run.companion = Process(companion_command(proxy.port, run.zenoh_port))
            try:
                started = time.monotonic()
                run.wait_sim_time(19.0, timeout_s=120.0)
                wall = time.monotonic() - started
                t, err, yaw_err, _ = errors_after_release(run)
            finally:
                run.companion.stop()
            dropped = proxy.dropped
    plant_log = run.plant.output()
    assert dropped > 100, dropped
    assert "sent again" in plant_log and "real-time pacing" not in plant_log, plant_log[-2000:]
    assert err[t >= 16.0].max() <= 0.05 and np.abs(yaw_err[t >= 16.0]).max() <= 0.05
    print(f"1 % loss: {dropped} datagrams dropped, 19 sim s in {wall:.1f} s wall")


def test_a_full_disk_under_the_companions_tlog_pauses_the_log_and_the_flight_converges(tmp_path):
    from tests.ibvs_common.tmpfs import fill, small_tmpfs

    with small_tmpfs(tmp_path / "disk", "1m") as disk:
        tlog = disk / "companion.tlog"
        with sitl(companion_extra=("--tlog", str(tlog))) as run:
            run.wait_sim_time(1.5)
            t0 = run.release_time()
            run.wait_sim_time(t0 + 2.0)
            fill(disk)  # the disk is full from here on, mid-flight
            run.wait_sim_time(t0 + 20.0)
            t, err, _, _ = errors_after_release(run)
            run.companion.popen.send_signal(signal.SIGTERM)
            code = run.companion.popen.wait(10.0)
            log = run.companion.output()
        size = tlog.stat().st_size
    assert code == 0 and "Traceback" not in log, log[-3000:]
    assert log.count("logging paused") == 1 and "writing again" not in log and "unhandled" not in log
    assert err[t >= 18.0].max() <= 0.05  # the setpoints never stopped: Case 1 converged as without a disk
    assert _status_count(log, "tlog_records_lost") > 1000 and size > 0


def test_a_companion_killed_in_flight_and_restarted_does_not_take_the_vehicle_back_from_its_failsafe():
    from tests.sitl_run import companion_command

    with sitl() as run:
        run.wait_sim_time(1.5)
        run.wait_sim_time(run.release_time() + 3.0)
        gcs = run.observer()
        hello(gcs)
        run.companion.popen.kill()  # SIGKILL: no LAND asked, the FC's offboard-loss failsafe takes over
        run.companion.popen.wait(5.0)
        failsafe = wait_for(gcs, "HEARTBEAT", 10.0, lambda m: m.custom_mode != OFFBOARD).custom_mode
        again = Process(companion_command(run.mavlink_port, run.zenoh_port))  # as systemd restarts it after 2 s
        try:
            deadline = time.monotonic() + 8.0
            while time.monotonic() < deadline:
                hb = wait_for(gcs, "HEARTBEAT", 3.0)
                assert hb.custom_mode != OFFBOARD, "the restarted companion took the vehicle back"
            log = again.output()
        finally:
            again.stop()
    assert failsafe != OFFBOARD
    assert "already armed" in log and "what=offboard" not in log and "what=arm" not in log


def test_lockstep_over_a_slow_link_says_so_and_a_stall_past_the_timeout_ends_the_run():
    # 50 ms each way: one exchange per round trip (0.04x real time at 250 Hz); the plant used to
    # crawl on without a word
    from tests.processes import DelayProxy
    from tests.sitl_run import companion_command

    with sitl(plant_extra=("--lockstep-timeout", "0.5", "--lockstep-timeout-action", "end"), start_companion=False) as run:
        with DelayProxy(run.mavlink_port, 0.0) as proxy:
            run.companion = Process(companion_command(proxy.port, run.zenoh_port))
            try:
                deadline = time.monotonic() + 60.0
                while run.truth.release_time_s() is None and time.monotonic() < deadline:
                    time.sleep(0.1)
                gcs = run.observer()
                hello(gcs)
                proxy.delay_s = 0.050
                slow = wait_for(gcs, "STATUSTEXT", 30.0, lambda m: m.text.startswith("lockstep slow"))
                proxy.delay_s = 0.6  # a round trip of 1.2 s, past the 0.5 s timeout
                code = run.plant.popen.wait(30.0)
            finally:
                run.companion.stop()
    log = run.plant.output()
    wait_ms = float(slow.text.split(": ")[1].split(" ms")[0])
    assert 80.0 <= wait_ms <= 400.0, slow.text
    assert code == 4, log[-2000:]
    assert "run ended" in log and "within 0.5 s" in log and "the link was slow" in log, log[-2000:]
