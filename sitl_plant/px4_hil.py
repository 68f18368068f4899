"""PX4's external-simulator (HIL) interface, the plant's side of it (pure: no sockets).

PX4 SITL (``simulator_mavlink``, ``src/modules/simulation/simulator_mavlink`` in PX4) connects
to the simulator on TCP 4560 and speaks MAVLink with it. Each lockstep step the simulator sends
HIL_SENSOR, whose ``time_usec`` becomes PX4's clock, and PX4 answers with one
HIL_ACTUATOR_CONTROLS: its motor outputs, 0..1, zeros while disarmed; ``flags`` bit 0 says
lockstep. HIL_GPS comes at a GPS rate, HIL_STATE_QUATERNION (ground truth) at the interval PX4
asks for with SET_MESSAGE_INTERVAL.

Units and frames, as PX4 reads them:

* HIL_SENSOR: accelerometer specific force (m/s^2) and gyroscope (rad/s) in body FRD; the
  magnetic field (gauss) in body FRD; ``abs_pressure`` (hPa), ``pressure_alt`` (m) and
  ``temperature`` (deg C) of the ISA atmosphere at the altitude; ``fields_updated`` 0x1FFF
  (every field), ``id`` 0 (the lockstep IMU).
* HIL_GPS: latitude and longitude in 1e-7 deg; altitude in mm AMSL; ``eph``/``epv`` in cm;
  speeds in cm/s, NED; course over ground in cdeg (65535 when unknown).
* HIL_STATE_QUATERNION: the attitude NED <- FRD, rates in FRD; position in 1e-7 deg and mm;
  velocity in cm/s NED; acceleration in mG.

The Earth's field is fixed at the World Magnetic Model's value for PX4's default home (Zurich,
2025): declination 3.2 deg east, inclination 63.5 deg, 0.479 gauss. PX4's EKF2 checks the
strength and the inclination against its own tables at the GPS position, so a different home
far away needs its own field.

Motors: PX4's quad '+' and quad X number their motors as ArduCopter does (motor 1 right or
front-right, 2 left or back-left, both CCW; 3 front or front-left, 4 back or back-right, CW), so
:data:`sitl_plant.ardupilot_json.FRAMES` places them; ``configs/px4/`` sets PX4's ``CA_ROTOR*``
to match. The motor model is linear: rotor thrust ``f = f_max * u`` for an output ``u`` in
[0, 1] (PX4's ``THR_MDL_FAC`` 0).
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_common.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, quat_to_matrix
from sitl_plant.gps import enu_to_geodetic
from sitl_plant.rigid_body import RigidBodyState

__all__ = ["FIELDS_UPDATED_ALL", "MAG_NED_GAUSS", "SENSOR_NOISE", "motor_thrusts", "isa_pressure_hpa", "hil_sensor", "hil_gps",
           "hil_state_quaternion"]

FIELDS_UPDATED_ALL = 0x1FFF
_DECLINATION, _INCLINATION, _FIELD_GAUSS = math.radians(3.2), math.radians(63.5), 0.479
MAG_NED_GAUSS = np.array([_FIELD_GAUSS * math.cos(_INCLINATION) * math.cos(_DECLINATION),
                          _FIELD_GAUSS * math.cos(_INCLINATION) * math.sin(_DECLINATION),
                          _FIELD_GAUSS * math.sin(_INCLINATION)])
"""The Earth's magnetic field (gauss, NED) at PX4's default home."""
SENSOR_NOISE = (0.005, 0.0005, 0.0005, 0.005)
"""White noise s.d. added to HIL_SENSOR: accelerometer (m/s^2), gyroscope (rad/s), magnetometer
(gauss), pressure (hPa), on top of the case's IMU noise. PX4's sensor validators take a reading
that repeats exactly for ~100 samples as stale (a vehicle held still reads constant values):
this keeps them moving, well below a real MEMS sensor's noise."""
_G = 9.80665


def motor_thrusts(controls, max_thrust_n: float) -> np.ndarray:
    """Thrust (N) of PX4's four motor outputs (0..1, clamped; NaN reads as 0), in PX4's motor
    order: ArduCopter's (:data:`sitl_plant.ardupilot_json.FRAMES`), which PX4's quad '+' and X share."""
    u = np.nan_to_num(np.asarray(controls[:4], dtype=float), nan=0.0)
    return max_thrust_n * np.clip(u, 0.0, 1.0)


def isa_pressure_hpa(altitude_m: float) -> float:
    """Static pressure (hPa) of the ISA troposphere at ``altitude_m`` AMSL."""
    return 1013.25 * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588


def _magnetometer_frd(quat_enu_flu: np.ndarray) -> np.ndarray:
    q_ned_frd = quat_enu_flu_to_ned_frd(quat_enu_flu)
    return quat_to_matrix(q_ned_frd).T @ MAG_NED_GAUSS


def hil_sensor(time_us: int, gyro_flu_rad_s, accel_flu_m_s2, state: RigidBodyState, origin_alt_m: float,
               rng: np.random.Generator | None = None) -> tuple:
    """The arguments of pymavlink's ``hil_sensor_send`` for this step (IMU readings body FLU); with
    ``rng``, :data:`SENSOR_NOISE` added."""
    accel = flu_to_frd(np.asarray(accel_flu_m_s2, dtype=float))
    gyro = flu_to_frd(np.asarray(gyro_flu_rad_s, dtype=float))
    mag = _magnetometer_frd(state.quat)
    altitude = origin_alt_m + float(state.position_m[2])
    pressure = isa_pressure_hpa(altitude)
    if rng is not None:
        n = SENSOR_NOISE
        accel, gyro, mag = (v + rng.normal(0.0, sd, 3) for v, sd in ((accel, n[0]), (gyro, n[1]), (mag, n[2])))
        pressure += float(rng.normal(0.0, n[3]))
    return (time_us, *accel.tolist(), *gyro.tolist(), *mag.tolist(), pressure, 0.0, altitude,
            15.0 - 0.0065 * altitude, FIELDS_UPDATED_ALL, 0)


def _geodetic(state: RigidBodyState, origin: tuple[float, float, float]) -> tuple[int, int, int]:
    east, north, up = state.position_m.tolist()
    lat, lon, alt = enu_to_geodetic(east, north, up, *origin)
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)


def hil_gps(time_us: int, state: RigidBodyState, origin: tuple[float, float, float]) -> tuple:
    """The arguments of pymavlink's ``hil_gps_send``: a 3D fix, 0.3 m / 0.4 m accuracy, 10 satellites."""
    lat, lon, alt = _geodetic(state, origin)
    vn, ve, vd = (round(v * 100) for v in enu_to_ned(state.velocity_m_s).tolist())
    speed = round(math.hypot(vn, ve))
    cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000 if speed else 65535
    return (time_us, 3, lat, lon, alt, 30, 40, speed, vn, ve, vd, cog, 10)


def hil_state_quaternion(time_us: int, state: RigidBodyState, accel_flu_m_s2, origin: tuple[float, float, float]) -> tuple:
    """The arguments of pymavlink's ``hil_state_quaternion_send`` (PX4's ground truth)."""
    lat, lon, alt = _geodetic(state, origin)
    q = quat_enu_flu_to_ned_frd(state.quat).tolist()
    p, q_rate, r = flu_to_frd(state.omega_rad_s).tolist()
    vx, vy, vz = (round(v * 100) for v in enu_to_ned(state.velocity_m_s).tolist())
    ax, ay, az = (round(a / _G * 1000) for a in flu_to_frd(np.asarray(accel_flu_m_s2, dtype=float)).tolist())
    airspeed = round(math.sqrt(vx * vx + vy * vy + vz * vz))
    return (time_us, q, p, q_rate, r, lat, lon, alt, vx, vy, vz, airspeed, airspeed, ax, ay, az)

