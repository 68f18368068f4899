"""Lockstep clock: the plant waits for each step's setpoint, so two runs are identical."""

import math
import time
from pathlib import Path

from companion.mavlink_io import mavutil
from tests.processes import ROOT, free_port, free_tcp_port, gcs_link, hello, plant_args, running, wait_for

mav = mavutil.mavlink
HOVER_CASE = str(Path(__file__).parent / "cases" / "hover1m.toml")
HOVER_THRUST = 0.9 * 9.81 / 24.0
SITL_PLANT = ROOT / "configs" / "sitl" / "plant.toml"


def _fly_lockstep(sim_seconds: float) -> tuple[list, float]:
    """Answer every step of a lockstep plant with a scripted setpoint; return the telemetry seen."""
    port = free_port()
    # the SITL config waits 1 s (not 0.1 s) for an answer, so a busy machine cannot break lockstep
    with running(plant_args(port, free_tcp_port(), "--config", str(SITL_PLANT), "--case", HOVER_CASE)) as proc:
        link = gcs_link(port)
        hello(link)
        record = []
        started = time.monotonic()
        offboard_step = 1100  # after 1.1 s of stream
        answered_zero = False
        while True:
            msg = link.recv_match(type=["HIGHRES_IMU", "ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=5.0)
            assert msg is not None, proc.output()
            kind = msg.get_type()
            if getattr(msg, "time_boot_ms", None) == 0 or getattr(msg, "time_usec", None) == 0 and answered_zero:
                continue  # step 0 is repeated until the first answer: keep one copy
            if kind != "HIGHRES_IMU":
                if kind != "STATUSTEXT" or not msg.text.startswith("lockstep"):
                    record.append((kind, tuple(msg.to_dict().values())))
                continue
            step = msg.time_usec // 1000
            if step > sim_seconds * 1000:
                break
            record.append(("HIGHRES_IMU", tuple(msg.to_dict().values())))
            answered_zero = True
            if step == offboard_step:
                link.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                assert wait_for(link, "COMMAND_ACK", 5.0).result == 0
                link.mav.command_long_send(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                assert wait_for(link, "COMMAND_ACK", 5.0).result == 0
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
    assert first == second
    print(f"lockstep: 2.5 s sim in {wall:.2f} s wall ({2.5 / wall:.2f}x real time)")
