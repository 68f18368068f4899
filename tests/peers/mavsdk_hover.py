"""A MAVSDK client (``mavsdk`` from PyPI: the native MAVSDK C++ core as ``libcmavsdk.so``) flying a
hover as a MAVSDK user writes it: connect, wait for health_all_ok and armable, arm, stream
attitude-rate setpoints, start offboard, hold, land, wait for the disarm.

Usage: ``python mavsdk_hover.py URL HOVER_THRUST CLIMB_THRUST CLIMB_S HOLD_S``: climb for CLIMB_S
at CLIMB_THRUST, then hold HOLD_S at HOVER_THRUST (thrust in [0, 1]). Prints one JSON line of what it saw;
exit 0 when every step succeeded, 1 otherwise (the JSON says which step failed).
"""

import json
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AttitudeRate, Offboard
from mavsdk.plugins.telemetry import FlightMode, Telemetry


def wait_for(what: str, condition, timeout_s: float, report: dict) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not within {timeout_s:g} s")
        time.sleep(0.05)
    report["steps"].append(what)


def main(url: str, hover_thrust: float, climb_thrust: float, climb_s: float, hold_s: float) -> int:
    report: dict = {"steps": [], "url": url}
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(url)
        system = mavsdk.first_autopilot(20.0)
        if system is None:
            raise TimeoutError("no autopilot within 20 s")
        report["steps"].append("autopilot")
        report["autopilot"] = str(system.autopilot_type())
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        wait_for("health_all_ok", telemetry.health_all_ok, 20.0, report)
        wait_for("armable", lambda: telemetry.health().is_armable, 10.0, report)
        setpoint = [AttitudeRate(0.0, 0.0, 0.0, 0.0)]  # body rates deg/s (FRD) and thrust
        offboard.set_attitude_rate(setpoint[0])
        stop = threading.Event()

        def stream() -> None:  # what an offboard program does: a setpoint at 50 Hz, always
            while not stop.is_set():
                offboard.set_attitude_rate(setpoint[0])
                time.sleep(0.02)

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        action.arm()  # then start offboard at once, as MAVSDK's examples do (PX4 wants one recent setpoint)
        report["steps"].append("arm")
        offboard.start()
        report["steps"].append("offboard")
        wait_for("flight mode OFFBOARD", lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5.0, report)
        setpoint[0] = AttitudeRate(0.0, 0.0, 0.0, climb_thrust)
        time.sleep(climb_s)
        target_m = -telemetry.position_velocity_ned().position.down_m
        altitudes = []
        hold_end = time.monotonic() + hold_s
        while time.monotonic() < hold_end:  # hold the altitude reached: PD on LOCAL_POSITION_NED
            pv = telemetry.position_velocity_ned()
            altitude, climb = -pv.position.down_m, -pv.velocity.down_m_s
            altitudes.append(altitude)
            thrust = hover_thrust + 0.1 * (target_m - altitude) - 0.1 * climb
            setpoint[0] = AttitudeRate(0.0, 0.0, 0.0, min(max(thrust, 0.0), 1.0))
            time.sleep(0.02)
        late = altitudes[len(altitudes) // 2:]
        report["hold_target_m"] = target_m
        report["hold_altitude_range_m"] = [min(late), max(late)]
        report["in_air_during_hold"] = telemetry.in_air()
        stop.set()
        streamer.join()
        action.land()
        report["steps"].append("land")
        wait_for("flight mode LAND", lambda: telemetry.flight_mode() == FlightMode.LAND, 5.0, report)
        wait_for("disarmed", lambda: not telemetry.armed(), 60.0, report)
        report["in_air_at_end"] = telemetry.in_air()
        report["ok"] = True
        return 0
    except Exception as exc:  # report what failed, in the JSON
        report["error"] = f"{type(exc).__name__}: {exc}"
        report["ok"] = False
        return 1
    finally:
        print(json.dumps(report), flush=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], *map(float, sys.argv[2:6])))
