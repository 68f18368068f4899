"""The plant's telemetry as MAVLink messages: plant state -> (pymavlink send method, arguments).

Pure: no socket is touched; the MAVLink server sends what :class:`StepTelemetry` builds, and
tests read it directly. Frames: the plant's FLU/ENU state goes out in MAVLink's FRD/NED
(:mod:`ibvs_common.frames`); HIGHRES_IMU's ``time_usec`` and every ``time_boot_ms`` are sim
time. LOCAL_POSITION_NED and GLOBAL_POSITION_INT are ground truth (the GPS is truth around
``[gps]`` origin); SYS_STATUS says gyro, accel, mag, GPS and AHRS present, enabled and healthy,
the pre-arm bit healthy while arming would be accepted, and ``errors_comm`` the inputs refused.
"""

from __future__ import annotations

import math
import time

from ibvs_common.frames import enu_to_ned, euler_ned_frd, flu_to_frd, quat_enu_flu_to_ned_frd, yaw_of
from ibvs_common.mavlink_io import mavutil
from sitl_plant.flight_controller import DESCENDING_MODES
from sitl_plant.gps import enu_to_geodetic
from sitl_plant.personality import Personality
from sitl_plant.plant import Plant

__all__ = ["StepTelemetry", "armable", "autopilot_version"]

mav = mavutil.mavlink
_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS)


def armable(plant: Plant) -> bool:
    """What the pre-arm bit says: an ARM command now would be accepted."""
    fc = plant.fc
    return fc.armed or not (fc.mode in DESCENDING_MODES and not plant.landed())


def autopilot_version() -> tuple[str, tuple]:
    """AUTOPILOT_VERSION: MAVLink 2, SET_ATTITUDE_TARGET, float parameters, COMMAND_INT."""
    caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
    return "autopilot_version_send", (caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)


class StepTelemetry:
    """The messages of the plant's current step; the IMU rates (FRD) and attitude (NED <- FRD)
    are converted once for the three messages that carry them. ``errors``: inputs refused so far."""

    def __init__(self, plant: Plant, personality: Personality, errors: int = 0):
        self.plant, self.personality, self.errors = plant, personality, errors
        self._imu = None

    def _rates_and_attitude(self):
        if self._imu is None:
            p = self.plant
            self._imu = flu_to_frd(p.imu_sample.gyro_rad_s), quat_enu_flu_to_ned_frd(p.reported_quat)
        return self._imu

    def message(self, name: str) -> tuple[str, tuple]:
        """(pymavlink send method, arguments) of the streamed message ``name``."""
        return getattr(self, f"_{name.lower()}")()

    def _heartbeat(self):
        fc = self.plant.fc
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if fc.armed else 0)
        state = (mav.MAV_STATE_CRITICAL if fc.mode in DESCENDING_MODES and fc.failsafe_count
                 else mav.MAV_STATE_ACTIVE if fc.armed else mav.MAV_STATE_STANDBY)
        me = self.personality
        return "heartbeat_send", (mav.MAV_TYPE_QUADROTOR, me.autopilot, base, me.custom_mode[fc.mode], state)

    def _system_time(self):
        return "system_time_send", (int(time.time() * 1e6), self.plant.fc_time_ms)

    def _timesync(self):
        return "timesync_send", (0, self.plant.fc_time_us * 1000)

    def _sys_status(self):
        present = _SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK
        health = _SENSORS | (mav.MAV_SYS_STATUS_PREARM_CHECK if armable(self.plant) else 0)
        return "sys_status_send", (present, present, health, 0, 16800, -1, -1, 0, min(self.errors, 65535), 0, 0, 0, 0)

    def _extended_sys_state(self):
        p = self.plant
        landed = (mav.MAV_LANDED_STATE_ON_GROUND if p.on_ground else mav.MAV_LANDED_STATE_LANDING if p.fc.mode in DESCENDING_MODES
                  else mav.MAV_LANDED_STATE_IN_AIR)
        return "extended_sys_state_send", (mav.MAV_VTOL_STATE_UNDEFINED, landed)

    def _attitude(self):
        rates, q_ned = self._rates_and_attitude()
        return "attitude_send", (self.plant.fc_time_ms, *euler_ned_frd(q_ned), *rates)

    def _attitude_quaternion(self):
        rates, q_ned = self._rates_and_attitude()
        return "attitude_quaternion_send", (self.plant.fc_time_ms, *q_ned, *rates)

    def _highres_imu(self):
        rates, _ = self._rates_and_attitude()
        accel = flu_to_frd(self.plant.imu_sample.accel_m_s2)
        return "highres_imu_send", (self.plant.fc_time_us, *accel, *rates, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 20.0, 0b111111)

    def _ned(self):
        s = self.plant.state
        return enu_to_ned(s.position_m), enu_to_ned(s.velocity_m_s)

    def _geodetic(self) -> tuple[int, int, int]:
        g, pos = self.plant.config.gps, self.plant.state.position_m
        lat, lon, alt = enu_to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]), g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)
        return round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)

    def _local_position_ned(self):
        pos, vel = self._ned()
        return "local_position_ned_send", (self.plant.fc_time_ms, *pos, *vel)

    def _global_position_int(self):
        pos, vel = self._ned()
        heading_cdeg = round(math.degrees(math.pi / 2 - yaw_of(self.plant.state.quat)) % 360.0 * 100) % 36000
        lat, lon, alt_mm = self._geodetic()
        v_cm = [round(v * 100) for v in vel]
        return "global_position_int_send", (self.plant.fc_time_ms, lat, lon, alt_mm, round(-pos[2] * 1000), *v_cm, heading_cdeg)

    def _gps_raw_int(self):
        _, vel = self._ned()
        lat, lon, alt_mm = self._geodetic()
        speed_cm = round(math.hypot(vel[0], vel[1]) * 100)
        course = round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100) % 36000 if speed_cm else 65535
        return "gps_raw_int_send", (self.plant.fc_time_us, mav.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm, 80, 120, speed_cm, course, 12)

    def _home_position(self):
        g = self.plant.config.gps
        return "home_position_send", (round(g.origin_lat_deg * 1e7), round(g.origin_lon_deg * 1e7), round(g.origin_alt_m * 1e3),
                                      0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.plant.fc_time_us)
