"""Lockstep clock: the plant waits for each step's setpoint, so two runs are identical.

The race this test once lost (1 of 170 on a loaded machine): the plant sent a command's ACK at
once but the STATUSTEXT it caused only at the end of its input poll, so an ARM sent fast enough
after the OFFBOARD ACK was handled in the same poll and the wire order became ACK, ACK, TEXT, TEXT
instead of ACK, TEXT, ACK, TEXT; the script, which dropped what came while it waited for an ACK,
then kept one STATUSTEXT more in one run. The plant now sends what a message caused before it
reads the next one, and the script records everything.
"""

import pytest
import math
import time
from pathlib import Path

from ibvs_common.mavlink_io import mavutil
from tests.processes import ROOT, free_port, free_tcp_port, gcs_link, hello, plant_args, running

pytestmark = pytest.mark.process

mav = mavutil.mavlink
HOVER_CASE = str(Path(__file__).parents[1] / "cases" / "hover1m.toml")
HOVER_THRUST = 0.9 * 9.81 / 24.0
SITL_PLANT = ROOT / "configs" / "sitl" / "plant.toml"


RECORDED = ["HIGHRES_IMU", "ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT", "COMMAND_ACK"]


def _fly_lockstep(sim_seconds: float) -> tuple[list, float]:
    """Answer every step of a lockstep plant with a scripted setpoint; return every message of the
    recorded kinds, in order (also those that arrive while the script waits for an ACK)."""
    port = free_port()
    # the SITL config waits 1 s (not 0.1 s) for an answer, so a busy machine cannot break lockstep
    with running(plant_args(port, free_tcp_port(), "--config", str(SITL_PLANT), "--case", HOVER_CASE)) as proc:
        link = gcs_link(port)
        hello(link)
        record = []
        started = time.monotonic()
        offboard_step = 1100  # after 1.1 s of stream
        answered_zero = False
        last_imu_step = -1

        def next_message():
            msg = link.recv_match(type=RECORDED, blocking=True, timeout=5.0)
            assert msg is not None, proc.output()
            return msg

        def keep(msg) -> None:
            if msg.get_type() != "HIGHRES_IMU":
                record.append((msg.get_type(), tuple(msg.to_dict().values())))

        def command(*args) -> None:
            link.mav.command_long_send(1, 1, *args)
            while (msg := next_message()).get_type() != "COMMAND_ACK":
                keep(msg)
            keep(msg)
            assert msg.result == 0

        while True:
            msg = next_message()
            if getattr(msg, "time_boot_ms", None) == 0 or getattr(msg, "time_usec", None) == 0 and answered_zero:
                continue  # step 0 is repeated until the first answer: keep one copy
            if msg.get_type() != "HIGHRES_IMU":
                keep(msg)
                continue
            step = msg.time_usec // 1000
            if step > sim_seconds * 1000:
                break
            if step == last_imu_step:
                continue  # sent again: our answer was slower than the plant's 10 ms resend (a busy machine)
            last_imu_step = step
            record.append(("HIGHRES_IMU", tuple(msg.to_dict().values())))
            answered_zero = True
            if step == offboard_step:
                command(mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            t = step / 1000.0
            rates = [0.3 * math.sin(2 * math.pi * t), -0.2 * math.cos(3 * t) + 0.2 * msg.ygyro, 0.1]
            link.mav.set_attitude_target_send(step, 1, 1, 128, [1, 0, 0, 0], *rates, HOVER_THRUST + 0.02 * math.sin(5 * t))
        wall = time.monotonic() - started
        link.close()
    return record, wall


def test_two_lockstep_runs_give_identical_telemetry():
    first, wall = _fly_lockstep(2.5)
    second, _ = _fly_lockstep(2.5)
    imu = [r for r in first if r[0] == "HIGHRES_IMU"]
    assert len(imu) == 2501  # every step 0 .. 2500 exactly once: nothing skipped, nothing repeated
    assert sum(r[0] == "LOCAL_POSITION_NED" for r in first) >= 120  # 50 Hz
    moving = [r for r in first if r[0] == "ATTITUDE"]
    assert max(abs(r[1][1]) for r in moving) > 0.05  # the vehicle really rolled
    texts = [r[1][2] for r in first if r[0] == "STATUSTEXT"]
    assert texts[:2] == ["mode STABILIZED -> OFFBOARD", "armed"]  # each after its own ACK, whatever the timing
    assert first == second
    print(f"lockstep: 2.5 s sim in {wall:.2f} s wall ({2.5 / wall:.2f}x real time)")


def test_lockstep_steps_without_waiting_once_the_flight_controller_lands_by_itself():
    """After LAND no setpoint can move the vehicle: the plant neither waits for the setpoints the
    companion stopped sending (1 s each, then real-time pacing, before) nor slows the run down;
    armed again in OFFBOARD it would wait again."""
    port = free_port()
    with running(plant_args(port, free_tcp_port(), "--config", str(SITL_PLANT), "--case", HOVER_CASE)) as proc:
        link = gcs_link(port)
        hello(link)
        landed_at = None
        while True:
            msg = link.recv_match(type=["HIGHRES_IMU", "STATUSTEXT"], blocking=True, timeout=5.0)
            assert msg is not None, proc.output()
            if msg.get_type() == "STATUSTEXT":
                if msg.text.startswith("landed, disarmed"):
                    break
                continue
            step = msg.time_usec // 1000
            if landed_at is not None:
                continue  # answer nothing once LAND is asked for, as the companion does
            if step == 1100:
                for command in ((mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0), (mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)):
                    link.mav.command_long_send(1, 1, *command)
                    assert link.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0).result == 0
            if step == 1600:
                link.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
                landed_at = (time.monotonic(), step)
                continue
            link.mav.set_attitude_target_send(step, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, HOVER_THRUST)
        wall = time.monotonic() - landed_at[0]
        sim = step - landed_at[1]
        link.close()
        log = proc.output()
    assert "flies by itself" in log and "real-time pacing" not in log, log[-2000:]
    # the descent from 1 m at 0.5 m/s and the 0.3 s landing detection: ~2 s of sim time
    assert sim >= 1500 and wall < sim / 1000, (sim, wall)  # faster than real time: it never paced
