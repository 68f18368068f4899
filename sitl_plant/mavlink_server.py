"""The plant's MAVLink side: telemetry out on every link, commands and setpoints in from any,
and routing between the links as a flight controller routes.

System 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2. HEARTBEAT says
MAV_TYPE_QUADROTOR and MAV_AUTOPILOT_PX4 with PX4's custom modes (main mode
<< 16 | sub mode << 24; see :data:`sitl_plant.flight_controller.PX4_MAIN_MODE`)
so that ground stations and companions treat it as PX4.

Personality (``[mavlink] autopilot``): ``px4`` as above; ``ardupilot`` plays
ArduCopter: HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA with ArduCopter's
mode numbers (STABILIZE 0, GUIDED_NOGPS 20, LAND 9; others refused, RTL 6
among them), DO_SET_MODE(1, mode number), GUIDED_NOGPS's rules (see
:mod:`sitl_plant.flight_controller`; SET_ATTITUDE_TARGET's thrust is a thrust,
as with ``GUID_OPTIONS = 8``), and no stream but HEARTBEAT until a client asks
(SET_MESSAGE_INTERVAL down to 2500 us exclusive, ArduCopter's limit at its
400 Hz loop, or REQUEST_DATA_STREAM).

Links: *onboard* links (the companion) stream at ``[telemetry]`` rates, *gcs*
links at ``[gcs_telemetry]`` rates; a client's SET_MESSAGE_INTERVAL changes
one message on its own link (GET_MESSAGE_INTERVAL reads it back). Streams (sim
time): ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU (FRD, NED; time_usec = sim
time); LOCAL_POSITION_NED and GLOBAL_POSITION_INT (ground truth; the GPS is
truth around ``[gps]`` origin); SYS_STATUS (gyro, accel, mag, GPS and AHRS
present, enabled and healthy; the pre-arm bit healthy while arming would be
accepted), EXTENDED_SYS_STATE (landed state), GPS_RAW_INT (3D fix);
HEARTBEAT, SYSTEM_TIME, a TIMESYNC request and HOME_POSITION (the origin);
CAMERA_TRIGGER (time_usec, seq) for every frame published on Zenoh, onboard
links only; STATUSTEXT for every mode change, refusal and failsafe, all links.

Routing, as the MAVLink routing rules say: a message from another system or
component is forwarded, unchanged (signature included), to every other link
that has seen its target (system, and component unless 0); a broadcast
(no target, or target system 0) goes to every other link. So a ground station
sees the companion's HEARTBEAT and STATUSTEXT, and a command it sends to
component 191 reaches the companion. Messages for 1/1 are handled, not forwarded.

In: SET_ATTITUDE_TARGET (type_mask 128: body rates + thrust; 7: attitude +
thrust; 0: attitude + body rates fed forward + thrust), SET_ACTUATOR_CONTROL_TARGET group 0 (roll, pitch, yaw torque,
thrust, normalized), COMMAND_LONG (ARM_DISARM 400, DO_SET_MODE 176, NAV_LAND
21, SET_MESSAGE_INTERVAL 511, GET_MESSAGE_INTERVAL 510, REQUEST_MESSAGE 512 of
any streamed message, AUTOPILOT_VERSION or HOME_POSITION,
REQUEST_AUTOPILOT_CAPABILITIES 520), SET_MODE, PARAM_REQUEST_LIST /
PARAM_REQUEST_READ / PARAM_SET, TIMESYNC. Unused COMMAND_LONG parameters may
hold anything (MAVSDK sends NaN). A PARAM_SET outside the parameter's bounds
(:data:`PARAMS`) is refused with a STATUSTEXT and the kept value echoed. Anything malformed (non-finite values, bad
CRC, bad signature) is counted by reason, logged once per reason, and ignored.
"""

from __future__ import annotations

import logging
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ibvs_common.frames import enu_to_ned, euler_ned_frd, flu_to_frd, frd_to_flu, quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu, yaw_of
from ibvs_common import mavlink_fastpath
from ibvs_common.logs import OnceLog, log_event, reason_key
from ibvs_common.mavlink_io import bad_data_reason, mavutil, open_link, px4_custom_mode
from ibvs_common.signing import Signing
from sitl_plant.config import Telemetry
from sitl_plant.flight_controller import DESCENDING_MODES, PX4_MAIN_MODE, AttitudeSetpoint, CommandResult, Mode, RateSetpoint, TorqueSetpoint
from sitl_plant.gps import enu_to_geodetic
from sitl_plant.plant import Plant

__all__ = ["MavlinkServer", "Link", "PARAMS", "STREAMS"]

log = logging.getLogger("sitl_plant.mavlink")
mav = mavutil.mavlink

_MODE_OF = {v: k for k, v in PX4_MAIN_MODE.items()}
ARDUCOPTER_MODE = {Mode.STABILIZED: 0, Mode.OFFBOARD: 20, Mode.AUTO_LAND: 9}
"""ArduCopter's custom mode number of each emulated mode (STABILIZE, GUIDED_NOGPS, LAND)."""
_ARDUCOPTER_MODE_OF = {v: k for k, v in ARDUCOPTER_MODE.items()}
_ARDUPILOT_MIN_INTERVAL_US = 2500
_DATA_STREAMS = {  # REQUEST_DATA_STREAM stream id -> the messages ArduPilot sends in it
    mav.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU",),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT"),
    mav.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    mav.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "HOME_POSITION"),
}
_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS)
_SELF = (1, mav.MAV_COMP_ID_AUTOPILOT1)

_FAST_SEND = {"attitude_quaternion_send": mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "highres_imu_send": mav.MAVLINK_MSG_ID_HIGHRES_IMU,
              "camera_trigger_send": mav.MAVLINK_MSG_ID_CAMERA_TRIGGER}


def _send_message(conn, method: str, args: tuple) -> None:
    """pymavlink's ``conn.mav.<method>(*args)``; the lockstep exchange's own messages through
    :func:`ibvs_common.mavlink_fastpath.send` (the same bytes)."""
    msg_id = _FAST_SEND.get(method)
    if msg_id is None:
        getattr(conn.mav, method)(*args)
    else:
        mavlink_fastpath.send(conn, msg_id, *args)


STREAMS = (
    ("HEARTBEAT", "heartbeat"), ("SYSTEM_TIME", "heartbeat"), ("TIMESYNC", "heartbeat"), ("HOME_POSITION", "heartbeat"),
    ("SYS_STATUS", "status"), ("EXTENDED_SYS_STATE", "status"), ("GPS_RAW_INT", "status"),
    ("ATTITUDE", "attitude"), ("ATTITUDE_QUATERNION", "imu"), ("HIGHRES_IMU", "imu"),
    ("LOCAL_POSITION_NED", "position"), ("GLOBAL_POSITION_INT", "position"),
)
"""The streamed messages in the order a step sends them, each with its ``Telemetry`` rate group."""
_STREAM_NAMES = {name for name, _ in STREAMS}


@dataclass(frozen=True)
class _Param:
    name: str
    section: str  # "fc" or "sim"
    field: str
    index: int | None = None  # element of a tuple field
    writable: bool = True
    low: float = 0.0  # a PARAM_SET outside [low, high] is refused and the value kept (as PX4 bounds them)
    high: float = math.inf

PARAMS = [
    _Param("FC_THR_MAX_N", "fc", "thrust_max_n", low=1.0, high=500.0),
    *[_Param(f"FC_TRQ_MAX_{a}", "fc", "torque_max_nm", i, low=0.001, high=100.0) for i, a in enumerate("RPY")],
    *[_Param(f"FC_RATE_K_{a}", "fc", "rate_gain_nm_s", i, low=0.001, high=100.0) for i, a in enumerate("XYZ")],
    *[_Param(f"FC_ATT_K_{a}", "fc", "attitude_gain_1_s", i, low=0.0, high=100.0) for i, a in enumerate("XYZ")],
    _Param("COM_OF_LOSS_T", "fc", "offboard_loss_timeout_s", low=0.1, high=60.0),  # PX4: 0-60 s
    _Param("FC_OFB_MIN_HZ", "fc", "offboard_min_rate_hz", low=0.5, high=1000.0),
    _Param("FC_OFB_MIN_S", "fc", "offboard_min_stream_s", low=0.0, high=10.0),
    _Param("MPC_LAND_SPEED", "fc", "land_speed_m_s", low=0.1, high=5.0),
    _Param("SIM_MASS_KG", "sim", "mass_kg", writable=False),
    _Param("SIM_STEP_S", "sim", "step_s", writable=False),
    _Param("SIM_IMU_RATE_HZ", "sim", "imu_rate_hz", writable=False),
    _Param("SIM_LOCKSTEP", "sim", "lockstep", writable=False),
    _Param("SIM_CAM_STALL_S", "fault", "camera_stall_s", high=600.0),
]
"""FC_TRQ_MAX_R/P/Y are the FRD roll/pitch/yaw torques (N m) of a normalized actuator control of 1;
FC_RATE_K_X/Y/Z the rate-loop gains (N m per rad/s, FLU axes: the same magnitudes in FRD).
SIM_CAM_STALL_S is fault injection: setting it to S stops the camera for S seconds of sim time."""


def _whole(param: float) -> int:
    """A COMMAND_LONG parameter as a whole number; NaN or inf (what clients such as MAVSDK put in
    unused parameters) reads as 0, as PX4 reads it."""
    return int(round(param)) if math.isfinite(param) else 0


@dataclass
class Link:
    """One MAVLink connection: its role, its streams (message -> steps between sends, 0 off), and
    the (system, component) pairs seen on it (for routing)."""

    conn: object
    role: str
    every: dict[str, int]
    seen: set = field(default_factory=set)

    @classmethod
    def open(cls, url: str, role: str, rates: Telemetry, step_s: float, signing: Signing | None,
             streams_unasked: bool = True) -> "Link":
        """``streams_unasked`` False: only HEARTBEAT until a client asks (ArduPilot's way)."""
        every = {name: _default_every(rates, step_s, name) if streams_unasked or name == "HEARTBEAT" else 0
                 for name, _ in STREAMS}
        return cls(open_link(url, *_SELF, signing), role, every)

    def defaults(self, rates: Telemetry, step_s: float, name: str) -> int:
        return _default_every(rates, step_s, name)


def _default_every(rates: Telemetry, step_s: float, name: str) -> int:
    """Steps between two ``name`` messages at the link's ``rates`` (ATTITUDE at most at the IMU rate)."""
    group = dict(STREAMS)[name]
    rate = getattr(rates, f"{group}_rate_hz")
    return _steps(min(rate, rates.imu_rate_hz) if group == "attitude" else rate, step_s)


def _steps(rate_hz: float, step_s: float) -> int:
    return max(1, round(1.0 / (rate_hz * step_s)))


class MavlinkServer:
    """Owns the links; ``poll`` handles and routes what arrived, ``send_step`` the telemetry of a step."""

    def __init__(self, urls: tuple[str, ...], plant: Plant, signing: Signing | None = None, gcs_urls: tuple[str, ...] = ()):
        if not urls and not gcs_urls:
            raise ValueError("at least one --mavlink URL is needed")
        self.plant = plant
        c = plant.config
        self.ardupilot = c.mavlink.autopilot == "ardupilot"
        self.signing = signing
        self._rates = {"onboard": c.telemetry, "gcs": c.gcs_telemetry}
        unasked = not self.ardupilot
        self.links = [Link.open(u, "onboard", c.telemetry, plant.step_s, signing, unasked) for u in urls]
        self.links += [Link.open(u, "gcs", c.gcs_telemetry, plant.step_s, signing, unasked) for u in gcs_urls]
        self.imu_sent = False  # whether the last send_step sent HIGHRES_IMU on an onboard link
        self._converted_step: int | None = None
        self._converted: tuple[np.ndarray, np.ndarray] | None = None
        self.rejected = OnceLog(log)
        self.event_listeners: list = []  # called with (sim time us, text) for every STATUSTEXT
        self.answered_step: int | None = None  # newest step whose setpoint arrived
        self.forwarded = 0

    def close(self) -> None:
        for link in self.links:
            link.conn.close()
        if self.signing is not None:
            self.signing.save()

    def fds(self) -> list[int]:
        return [link.conn.fd for link in self.links if getattr(link.conn, "fd", None) is not None]

    # ---- out ----------------------------------------------------------------------
    def _send(self, method: str, *args, role: str | None = None) -> None:
        for link in self.links:
            if role is None or link.role == role:
                _send_message(link.conn, method, args)

    def send_statustexts(self) -> None:
        for text in self.plant.fc.events:
            severity = mav.MAV_SEVERITY_CRITICAL if "failsafe" in text else mav.MAV_SEVERITY_WARNING if "refused" in text else mav.MAV_SEVERITY_INFO
            log.info("statustext: %s", text)
            for listener in self.event_listeners:
                listener(self.plant.time_us, text)
            self._send("statustext_send", severity, text[:50].encode())
        self.plant.fc.events.clear()

    def heartbeat(self) -> None:
        method, args = self._message("HEARTBEAT")
        self._send(method, *args)

    def camera_trigger(self, stamp_us: int, seq: int) -> None:
        self._send("camera_trigger_send", stamp_us, seq, role="onboard")

    def armable(self) -> bool:
        """What the pre-arm bit says: an ARM command now would be accepted."""
        fc = self.plant.fc
        return fc.armed or not (fc.mode in DESCENDING_MODES and not self.plant.landed())

    def _geodetic(self) -> tuple[int, int, int]:
        g, pos = self.plant.config.gps, self.plant.state.position_m
        lat, lon, alt = enu_to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]), g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)
        return round(lat * 1e7), round(lon * 1e7), round(alt * 1e3)

    def _message(self, name: str) -> tuple[str, tuple]:
        """(pymavlink send method, arguments) of a streamed message at the plant's current step."""
        p = self.plant
        fc = p.fc
        if name == "HEARTBEAT":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if fc.armed else 0)
            state = (mav.MAV_STATE_CRITICAL if fc.mode in DESCENDING_MODES and fc.failsafe_count
                     else mav.MAV_STATE_ACTIVE if fc.armed else mav.MAV_STATE_STANDBY)
            if self.ardupilot:
                return "heartbeat_send", (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ARDUCOPTER_MODE[fc.mode], state)
            return "heartbeat_send", (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, px4_custom_mode(*PX4_MAIN_MODE[fc.mode]), state)
        if name == "SYSTEM_TIME":
            return "system_time_send", (int(time.time() * 1e6), p.time_ms)
        if name == "TIMESYNC":
            return "timesync_send", (0, p.time_us * 1000)
        if name == "SYS_STATUS":
            present = _SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK
            health = _SENSORS | (mav.MAV_SYS_STATUS_PREARM_CHECK if self.armable() else 0)
            errors = min(self.rejected.total(), 65535)
            return "sys_status_send", (present, present, health, 0, 16800, -1, -1, 0, errors, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            landed = (mav.MAV_LANDED_STATE_ON_GROUND if p.on_ground else mav.MAV_LANDED_STATE_LANDING if fc.mode in DESCENDING_MODES
                      else mav.MAV_LANDED_STATE_IN_AIR)
            return "extended_sys_state_send", (mav.MAV_VTOL_STATE_UNDEFINED, landed)
        if name in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU"):
            imu = p.imu_sample
            rates, q_ned = self._rates_and_attitude_frd_ned()
            if name == "ATTITUDE":
                return "attitude_send", (p.time_ms, *euler_ned_frd(q_ned), *rates)
            if name == "ATTITUDE_QUATERNION":
                return "attitude_quaternion_send", (p.time_ms, *q_ned, *rates)
            accel = flu_to_frd(imu.accel_m_s2)
            return "highres_imu_send", (p.time_us, *accel, *rates, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 20.0, 0b111111)
        pos, vel = enu_to_ned(p.state.position_m), enu_to_ned(p.state.velocity_m_s)
        if name == "LOCAL_POSITION_NED":
            return "local_position_ned_send", (p.time_ms, *pos, *vel)
        heading_cdeg = round(math.degrees(math.pi / 2 - yaw_of(p.state.quat)) % 360.0 * 100) % 36000
        lat, lon, alt_mm = self._geodetic()
        if name == "GLOBAL_POSITION_INT":
            v_cm = [round(v * 100) for v in vel]
            return "global_position_int_send", (p.time_ms, lat, lon, alt_mm, round(-pos[2] * 1000), *v_cm, heading_cdeg)
        if name == "GPS_RAW_INT":
            speed_cm = round(math.hypot(vel[0], vel[1]) * 100)
            course = round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100) % 36000 if speed_cm else 65535
            return "gps_raw_int_send", (p.time_us, mav.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm, 80, 120, speed_cm, course, 12)
        if name == "HOME_POSITION":
            g = p.config.gps
            return "home_position_send", (round(g.origin_lat_deg * 1e7), round(g.origin_lon_deg * 1e7), round(g.origin_alt_m * 1e3),
                                          0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, p.time_us)
        raise KeyError(name)

    def _rates_and_attitude_frd_ned(self) -> tuple[np.ndarray, np.ndarray]:
        """The IMU rates (FRD) and reported attitude (NED <- FRD) of the current step, converted once
        per step for the three messages that carry them."""
        if self._converted_step != self.plant.k:
            p = self.plant
            self._converted = flu_to_frd(p.imu_sample.gyro_rad_s), quat_enu_flu_to_ned_frd(p.reported_quat)
            self._converted_step = p.k
        return self._converted

    @contextmanager
    def one_write_per_link(self):
        """What is sent inside goes out as one write per link: on UDP one datagram per step, as
        PX4's and ArduPilot's MAVLink modules pack theirs (a receiver parses the packets of a
        datagram in order). A lockstep step then wakes the companion once, not once per packet."""
        pending = []
        for link in self.links:
            chunks: list[bytes] = []
            link.conn.write = chunks.append  # pymavlink's send() ends in conn.write(packet)
            pending.append((link.conn, chunks))
        try:
            yield
        finally:
            for conn, chunks in pending:
                del conn.write  # the class's own write again
                if chunks:
                    conn.write(b"".join(chunks))

    def send_step(self) -> None:
        """Telemetry due at the plant's current step, on each link at its own rates."""
        k = self.plant.k
        built: dict[str, tuple] = {}
        self.imu_sent = False
        for name, _ in STREAMS:
            for link in self.links:
                every = link.every[name]
                if every and k % every == 0:
                    if name not in built:
                        built[name] = self._message(name)
                    method, args = built[name]
                    _send_message(link.conn, method, args)
                    self.imu_sent |= name == "HIGHRES_IMU" and link.role == "onboard"
        self.send_statustexts()

    def resend_imu(self) -> None:
        """The current step's ATTITUDE_QUATERNION and HIGHRES_IMU again, on the onboard links
        that stream them (lockstep: a lost sample or a lost answer must not stall the run)."""
        for name in ("ATTITUDE_QUATERNION", "HIGHRES_IMU"):
            method, args = self._message(name)
            for link in self.links:
                if link.role == "onboard" and link.every["HIGHRES_IMU"]:
                    _send_message(link.conn, method, args)

    # ---- in -------------------------------------------------------------------------
    def poll(self) -> int:
        """Handle (and route) every message waiting on every link; returns how many were read."""
        count = 0
        for link in self.links:
            try:
                for msg in mavlink_fastpath.messages(link.conn):
                    count += 1
                    if len(self.links) > 1:
                        self._route(link, msg)
                    self._handle(link, msg)
                    # what handling this message said goes out before the next message is read, so the
                    # order of ACKs and STATUSTEXTs on the wire never depends on how fast a peer answers
                    self.send_statustexts()
            except (OSError, ValueError) as exc:
                self._reject(f"link error: {exc}")
        return count

    def _route(self, came_in: Link, msg) -> None:
        """Forward ``msg`` as the MAVLink routing rules say (module docstring)."""
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if source == _SELF or msg.get_type() == "BAD_DATA":
            return
        came_in.seen.add(source)
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if (target_system, target_component) == _SELF:
            return
        raw = None
        for link in self.links:
            if link is came_in:
                continue
            if target_system == 0 or any(s == target_system and (target_component == 0 or c == target_component)
                                         for s, c in link.seen):
                raw = raw or msg.get_msgbuf()
                link.conn.write(raw)
                self.forwarded += 1

    def _reject(self, reason: str) -> None:
        self.rejected(reason_key(reason), reason, "rejected_input")

    def _handle(self, link, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._reject(bad_data_reason(str(getattr(msg, "reason", ""))))
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            try:
                handler(link, msg)
            except Exception as exc:  # a message we cannot use must not stop the plant
                self._reject(f"{kind} not handled: {type(exc).__name__}: {exc}")

    def _for_us(self, msg) -> bool:
        return getattr(msg, "target_system", 1) in (0, 1)

    def _on_set_attitude_target(self, link, msg) -> None:
        if not self._for_us(msg):
            return
        values = [*msg.q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust]
        if not all(math.isfinite(v) for v in values):
            self._reject("non-finite SET_ATTITUDE_TARGET")
            return
        mask = msg.type_mask
        thrust = float(msg.thrust)
        rates_frd = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
        if mask & 128:
            if mask & 0b11 and not self.ardupilot:
                # PX4's mavlink_receiver takes body rates only with both the roll- and the pitch-rate
                # ignore bits clear; with the attitude ignored too, nothing is a setpoint
                self._reject("SET_ATTITUDE_TARGET ignores the attitude and a roll or pitch rate: no setpoint (PX4's rule)")
                return
            if mask & 0b100:
                rates_frd[2] = 0.0  # the yaw rate ignored: none asked
            sp = RateSetpoint(frd_to_flu(rates_frd), thrust)
        else:
            q = np.array(msg.q, dtype=float)
            norm = float(np.linalg.norm(q))
            if abs(norm - 1.0) > 1e-3:
                self._reject("SET_ATTITUDE_TARGET quaternion not unit")
                return
            feedforward = frd_to_flu(rates_frd) if mask & 0b111 == 0 else None  # no rate ignored: rates fed forward
            sp = AttitudeSetpoint(quat_ned_frd_to_enu_flu(q / norm), thrust, feedforward)
        self._accept_setpoint(sp, stamp_step=msg.time_boot_ms / (self.plant.step_s * 1e3))

    def _on_set_actuator_control_target(self, link, msg) -> None:
        if msg.group_mlx != 0:
            self._reject(f"actuator control group unsupported: {msg.group_mlx} (only 0)")
            return
        controls = np.array(msg.controls[:4], dtype=float)
        if not np.all(np.isfinite(controls)):
            self._reject("non-finite SET_ACTUATOR_CONTROL_TARGET")
            return
        sp = TorqueSetpoint(frd_to_flu(controls[:3]), float(controls[3]))
        self._accept_setpoint(sp, stamp_step=msg.time_usec / (self.plant.step_s * 1e6))

    def _accept_setpoint(self, sp, stamp_step: float) -> None:
        self.plant.fc.on_setpoint(sp, self.plant.time_s)
        step = int(round(stamp_step))
        if step > self.plant.k:
            if self.plant.config.clock.mode == "lockstep":  # a stamp from the future must not unlock the clock
                self._reject("lockstep setpoint stamped ahead of the plant's clock (applied, answers no step)")
            return
        if self.answered_step is None or step > self.answered_step:
            self.answered_step = step

    def _ack(self, link, msg, result: CommandResult) -> None:
        link.conn.mav.command_ack_send(msg.command, result.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _on_command_long(self, link, msg) -> None:
        if not self._for_us(msg):
            return
        p, cmd = self.plant, msg.command
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            result = p.fc.request_arm(_whole(msg.param1) == 1, force=_whole(msg.param2) == 21196, landed=p.landed())
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(_whole(msg.param1), _whole(msg.param2), _whole(msg.param3))
        elif cmd == mav.MAV_CMD_NAV_LAND:
            result = p.fc.request_land(p.state.quat)
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, _whole(msg.param1), msg.param2)
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_interval(link, _whole(msg.param1))
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(link, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(link, _whole(msg.param1))
        else:
            result = CommandResult(3, f"command {cmd} unsupported")
        if log.isEnabledFor(logging.DEBUG):
            log_event(log, "command", logging.DEBUG, command=cmd, source=f"{msg.get_srcSystem()}/{msg.get_srcComponent()}",
                      link=link.role, result=result.result, reason=result.reason or "-")
        self._ack(link, msg, result)

    @staticmethod
    def _name_of(message_id: int) -> str | None:
        cls = mav.mavlink_map.get(message_id)
        return cls.msgname if cls is not None else None

    def _set_interval(self, link: Link, message_id: int, interval_us: float) -> CommandResult:
        """SET_MESSAGE_INTERVAL on ``link``: interval (us) > 0 sets it (at most one per step), -1
        stops the message, 0 restores the link's default."""
        name = self._name_of(message_id)
        if name not in _STREAM_NAMES or not math.isfinite(interval_us):
            return CommandResult(mav.MAV_RESULT_DENIED, f"message {message_id} is not streamed")
        if interval_us == -1:
            link.every[name] = 0
        elif interval_us == 0:
            link.every[name] = link.defaults(self._rates[link.role], self.plant.step_s, name)
        elif self.ardupilot and 0 < interval_us <= _ARDUPILOT_MIN_INTERVAL_US:
            return CommandResult(mav.MAV_RESULT_DENIED, f"interval below {_ARDUPILOT_MIN_INTERVAL_US} us (400 Hz loop)")
        elif interval_us > 0:
            link.every[name] = max(1, round(interval_us * 1e-6 / self.plant.step_s))
        else:
            return CommandResult(mav.MAV_RESULT_DENIED, "interval must be > 0, 0 or -1")
        return CommandResult(mav.MAV_RESULT_ACCEPTED)

    def _get_interval(self, link: Link, message_id: int) -> CommandResult:
        name = self._name_of(message_id)
        if name not in _STREAM_NAMES:
            return CommandResult(mav.MAV_RESULT_DENIED, f"message {message_id} is not streamed")
        every = link.every[name]
        link.conn.mav.message_interval_send(message_id, round(every * self.plant.step_s * 1e6) if every else -1)
        return CommandResult(mav.MAV_RESULT_ACCEPTED)

    def _request_message(self, link: Link, message_id: int) -> CommandResult:
        """REQUEST_MESSAGE: AUTOPILOT_VERSION, or any streamed message, once, on ``link``."""
        if message_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send_autopilot_version(link)
            return CommandResult(mav.MAV_RESULT_ACCEPTED)
        name = self._name_of(message_id)
        if name not in _STREAM_NAMES:
            return CommandResult(mav.MAV_RESULT_DENIED, f"message {message_id} cannot be requested")
        method, args = self._message(name)
        _send_message(link.conn, method, args)
        return CommandResult(mav.MAV_RESULT_ACCEPTED)

    def _set_mode(self, base_mode: int, main: int, sub: int) -> CommandResult:
        """DO_SET_MODE: PX4's (main, sub) custom mode, or ArduCopter's mode number in ``main``."""
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandResult(2, "only custom modes are supported")
        if self.ardupilot:
            mode = _ARDUCOPTER_MODE_OF.get(main)
            if mode is None:
                self.plant.fc.events.append(f"mode refused: ArduCopter mode {main} not emulated")
                return CommandResult(2, "mode not emulated")
            return self.plant.fc.request_mode(mode, self.plant.time_s, self.plant.state.quat)
        mode = _MODE_OF.get((main, sub)) or _MODE_OF.get((main, 0))
        if mode is None:
            self.plant.fc.events.append(f"mode refused: PX4 mode {main}/{sub} not emulated")
            return CommandResult(2, "mode not emulated")
        return self.plant.fc.request_mode(mode, self.plant.time_s, self.plant.state.quat)

    def _on_set_mode(self, link, msg) -> None:
        if msg.target_system in (0, 1):
            custom = msg.custom_mode
            if self.ardupilot:
                self._set_mode(msg.base_mode, custom, 0)
            else:
                self._set_mode(msg.base_mode, (custom >> 16) & 0xFF, (custom >> 24) & 0xFF)

    def _on_request_data_stream(self, link, msg) -> None:
        """ArduPilot's older stream request (what MAVProxy sends): a group of messages at a rate."""
        if not self.ardupilot or not self._for_us(msg):
            return
        groups = _DATA_STREAMS.values() if msg.req_stream_id == mav.MAV_DATA_STREAM_ALL else [_DATA_STREAMS.get(msg.req_stream_id, ())]
        every = _steps(msg.req_message_rate, self.plant.step_s) if msg.start_stop and msg.req_message_rate > 0 else 0
        for names in groups:
            for name in names:
                link.every[name] = every

    def _send_autopilot_version(self, link) -> None:
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        link.conn.mav.autopilot_version_send(caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)

    def _on_timesync(self, link, msg) -> None:
        if msg.tc1 == 0:
            link.conn.mav.timesync_send(self.plant.time_us * 1000, msg.ts1)

    # ---- parameters ---------------------------------------------------------------
    def _param_value(self, param: _Param) -> float:
        p = self.plant
        if param.section == "fault":
            return max(0.0, p.camera_stalled_until_s - p.time_s)
        if param.section == "fc":
            value = getattr(p.fc.params, param.field)
        else:
            value = {"mass_kg": p.config.vehicle.mass_kg, "step_s": p.step_s, "imu_rate_hz": p.config.telemetry.imu_rate_hz,
                     "lockstep": 1.0 if p.config.clock.mode == "lockstep" else 0.0}[param.field]
        return float(value[param.index] if param.index is not None else value)

    def _send_param(self, link, index: int) -> None:
        param = PARAMS[index]
        link.conn.mav.param_value_send(param.name.encode(), self._param_value(param), mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), index)

    def _find_param(self, name, index: int) -> int | None:
        name = name.decode() if isinstance(name, bytes) else name
        if 0 <= index < len(PARAMS) and not name:
            return index
        for i, param in enumerate(PARAMS):
            if param.name == name.rstrip("\x00"):
                return i
        return None

    def _on_param_request_list(self, link, msg) -> None:
        for i in range(len(PARAMS)):
            self._send_param(link, i)

    def _on_param_request_read(self, link, msg) -> None:
        i = self._find_param(msg.param_id, msg.param_index)
        if i is not None:
            self._send_param(link, i)

    def _on_param_set(self, link, msg) -> None:
        if not self._for_us(msg):
            return
        i = self._find_param(msg.param_id, -1)
        if i is None:
            self._reject("PARAM_SET of an unknown parameter")
            return
        param = PARAMS[i]
        value = float(msg.param_value)
        if not param.writable:
            self.plant.fc.events.append(f"param {param.name} refused: read-only")
        elif not (math.isfinite(value) and param.low <= value <= param.high):
            self.plant.fc.events.append(f"param {param.name} refused: {value:g} outside [{param.low:g}, {param.high:g}]")
        elif param.section == "fault":
            self.plant.stall_camera(value)
        else:
            fc_params = self.plant.fc.params
            if param.index is None:
                setattr(fc_params, param.field, value)
            else:
                items = list(getattr(fc_params, param.field))
                items[param.index] = value
                setattr(fc_params, param.field, tuple(items))
        self._send_param(link, i)
