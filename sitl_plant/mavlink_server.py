"""The plant's MAVLink side: telemetry out on every link, commands and setpoints in from any.

System 1, component 1 (MAV_COMP_ID_AUTOPILOT1), MAVLink 2. HEARTBEAT says
MAV_TYPE_QUADROTOR and MAV_AUTOPILOT_PX4 with PX4's custom modes (main mode
<< 16 | sub mode << 24; see :data:`sitl_plant.flight_controller.PX4_MAIN_MODE`)
so that ground stations and companions treat it as PX4.

Telemetry (sim-time rates from ``[telemetry]``): ATTITUDE, ATTITUDE_QUATERNION,
HIGHRES_IMU (FRD, NED; time_usec = sim time) at the IMU rate;
LOCAL_POSITION_NED (ground truth); SYS_STATUS; HEARTBEAT, SYSTEM_TIME and a
TIMESYNC request at 1 Hz; CAMERA_TRIGGER (time_usec, seq) for every frame
published on Zenoh; STATUSTEXT for every mode change, refusal and failsafe.

In: SET_ATTITUDE_TARGET (type_mask 128: body rates + thrust; 7: attitude +
thrust), SET_ACTUATOR_CONTROL_TARGET group 0 (roll, pitch, yaw torque,
thrust, normalized), COMMAND_LONG (ARM_DISARM 400, DO_SET_MODE 176, NAV_LAND
21, REQUEST_MESSAGE 512, REQUEST_AUTOPILOT_CAPABILITIES 520), SET_MODE,
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, TIMESYNC. Anything
malformed (non-finite values, bad CRC, bad signature) is counted by reason,
logged once per reason, and ignored.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from companion.frames import enu_to_ned, euler_ned_frd, flu_to_frd, frd_to_flu, quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu
from companion.logs import OnceLog, reason_key
from companion.mavlink_io import mavutil, open_link, px4_custom_mode
from sitl_plant.flight_controller import PX4_MAIN_MODE, AttitudeSetpoint, CommandResult, Mode, RateSetpoint, TorqueSetpoint
from sitl_plant.plant import Plant

__all__ = ["MavlinkServer", "PARAMS"]

log = logging.getLogger("sitl_plant.mavlink")
mav = mavutil.mavlink

_MODE_OF = {v: k for k, v in PX4_MAIN_MODE.items()}


@dataclass(frozen=True)
class _Param:
    name: str
    section: str  # "fc" or "sim"
    field: str
    index: int | None = None  # element of a tuple field
    writable: bool = True


PARAMS = [
    _Param("FC_THR_MAX_N", "fc", "thrust_max_n"),
    *[_Param(f"FC_TRQ_MAX_{a}", "fc", "torque_max_nm", i) for i, a in enumerate("RPY")],
    *[_Param(f"FC_RATE_K_{a}", "fc", "rate_gain_nm_s", i) for i, a in enumerate("XYZ")],
    *[_Param(f"FC_ATT_K_{a}", "fc", "attitude_gain_1_s", i) for i, a in enumerate("XYZ")],
    _Param("COM_OF_LOSS_T", "fc", "offboard_loss_timeout_s"),
    _Param("FC_OFB_MIN_HZ", "fc", "offboard_min_rate_hz"),
    _Param("FC_OFB_MIN_S", "fc", "offboard_min_stream_s"),
    _Param("MPC_LAND_SPEED", "fc", "land_speed_m_s"),
    _Param("SIM_MASS_KG", "sim", "mass_kg", writable=False),
    _Param("SIM_STEP_S", "sim", "step_s", writable=False),
    _Param("SIM_IMU_RATE_HZ", "sim", "imu_rate_hz", writable=False),
    _Param("SIM_LOCKSTEP", "sim", "lockstep", writable=False),
    _Param("SIM_CAM_STALL_S", "fault", "camera_stall_s"),
]
"""FC_TRQ_MAX_R/P/Y are the FRD roll/pitch/yaw torques (N m) of a normalized actuator control of 1;
FC_RATE_K_X/Y/Z the rate-loop gains (N m per rad/s, FLU axes: the same magnitudes in FRD).
SIM_CAM_STALL_S is fault injection: setting it to S stops the camera for S seconds of sim time."""


def _whole(param: float) -> int:
    """A COMMAND_LONG parameter as a whole number; NaN or inf (what clients such as MAVSDK put in
    unused parameters) reads as 0, as PX4 reads it."""
    return int(round(param)) if math.isfinite(param) else 0


class MavlinkServer:
    """Owns the links; ``poll`` handles what arrived, ``send_step`` the telemetry of a step."""

    def __init__(self, urls: tuple[str, ...], plant: Plant, signing_key: bytes | None = None):
        if not urls:
            raise ValueError("at least one --mavlink URL is needed")
        self.plant = plant
        self.links = [open_link(u, 1, mav.MAV_COMP_ID_AUTOPILOT1, signing_key) for u in urls]
        self.rejected = OnceLog(log)
        self.event_listeners: list = []  # called with (sim time us, text) for every STATUSTEXT
        self.answered_step: int | None = None  # newest step whose setpoint arrived
        c = plant.config.telemetry
        self._every = {
            "imu": max(1, round(1.0 / (c.imu_rate_hz * plant.step_s))),
            "position": max(1, round(1.0 / (c.position_rate_hz * plant.step_s))),
            "status": max(1, round(1.0 / (c.status_rate_hz * plant.step_s))),
            "heartbeat": max(1, round(1.0 / (c.heartbeat_rate_hz * plant.step_s))),
        }
        self._boot_wall = time.time()

    def close(self) -> None:
        for link in self.links:
            link.close()

    def fds(self) -> list[int]:
        return [link.fd for link in self.links if getattr(link, "fd", None) is not None]

    # ---- out ----------------------------------------------------------------------
    def _send(self, method: str, *args) -> None:
        for link in self.links:
            getattr(link.mav, method)(*args)

    def send_statustexts(self) -> None:
        for text in self.plant.fc.events:
            severity = mav.MAV_SEVERITY_CRITICAL if "failsafe" in text else mav.MAV_SEVERITY_WARNING if "refused" in text else mav.MAV_SEVERITY_INFO
            log.info("statustext: %s", text)
            for listener in self.event_listeners:
                listener(self.plant.time_us, text)
            self._send("statustext_send", severity, text[:50].encode())
        self.plant.fc.events.clear()

    def heartbeat(self) -> None:
        fc = self.plant.fc
        main, sub = PX4_MAIN_MODE[fc.mode]
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if fc.armed else 0)
        state = mav.MAV_STATE_CRITICAL if fc.mode == Mode.AUTO_LAND and fc.failsafe_count else mav.MAV_STATE_ACTIVE if fc.armed else mav.MAV_STATE_STANDBY
        self._send("heartbeat_send", mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, px4_custom_mode(main, sub), state)

    def camera_trigger(self, stamp_us: int, seq: int) -> None:
        self._send("camera_trigger_send", stamp_us, seq)

    def send_step(self) -> None:
        """Telemetry due at the plant's current step."""
        p, k = self.plant, self.plant.k
        if k % self._every["heartbeat"] == 0:
            self.heartbeat()
            self._send("system_time_send", int(time.time() * 1e6), p.time_ms)
            self._send("timesync_send", 0, p.time_us * 1000)
        if k % self._every["status"] == 0:
            sensors = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            errors = min(self.rejected.total(), 65535)
            self._send("sys_status_send", sensors, sensors, sensors, 0, 16800, -1, -1, 0, errors, 0, 0, 0, 0)
        if k % self._every["imu"] == 0:
            s, imu = p.state, p.imu_sample
            q_ned = quat_enu_flu_to_ned_frd(s.quat)
            roll, pitch, yaw = euler_ned_frd(q_ned)
            rates = flu_to_frd(imu.gyro_rad_s)
            accel = flu_to_frd(imu.accel_m_s2)
            self._send("attitude_send", p.time_ms, roll, pitch, yaw, *rates)
            self._send("attitude_quaternion_send", p.time_ms, *q_ned, *rates)
            self._send("highres_imu_send", p.time_us, *accel, *rates, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 20.0, 0b111111)
        if k % self._every["position"] == 0:
            pos, vel = enu_to_ned(p.state.position_m), enu_to_ned(p.state.velocity_m_s)
            self._send("local_position_ned_send", p.time_ms, *pos, *vel)
        self.send_statustexts()

    # ---- in -------------------------------------------------------------------------
    def poll(self) -> int:
        """Handle every message waiting on every link; returns how many were read."""
        count = 0
        for link in self.links:
            while True:
                try:
                    msg = link.recv_msg()
                except (OSError, ValueError) as exc:
                    self._reject(f"link error: {exc}")
                    break
                if msg is None:
                    break
                count += 1
                self._handle(link, msg)
                # what handling this message said goes out before the next message is read, so the
                # order of ACKs and STATUSTEXTs on the wire never depends on how fast a peer answers
                self.send_statustexts()
        return count

    def _reject(self, reason: str) -> None:
        self.rejected(reason_key(reason), reason, "rejected_input")

    def _handle(self, link, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = getattr(msg, "reason", "bad data")
            self._reject("bad signature" if "signature" in reason.lower() else "bad data")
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
        if mask & 128:
            sp = RateSetpoint(frd_to_flu(np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])), thrust)
        else:
            q = np.array(msg.q, dtype=float)
            norm = float(np.linalg.norm(q))
            if abs(norm - 1.0) > 1e-3:
                self._reject("SET_ATTITUDE_TARGET quaternion not unit")
                return
            sp = AttitudeSetpoint(quat_ned_frd_to_enu_flu(q / norm), thrust)
        self._accept_setpoint(sp, stamp_step=msg.time_boot_ms / (self.plant.step_s * 1e3))

    def _on_set_actuator_control_target(self, link, msg) -> None:
        if msg.group_mlx != 0:
            self._reject(f"actuator control group {msg.group_mlx} unsupported")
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
        link.mav.command_ack_send(msg.command, result.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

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
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or (cmd == mav.MAV_CMD_REQUEST_MESSAGE and _whole(msg.param1) == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION):
            result = CommandResult(0)
            self._send_autopilot_version(link)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE and _whole(msg.param1) == mav.MAVLINK_MSG_ID_HEARTBEAT:
            result = CommandResult(0)
            self.heartbeat()
        else:
            result = CommandResult(3, f"command {cmd} unsupported")
        self._ack(link, msg, result)

    def _set_mode(self, base_mode: int, main: int, sub: int) -> CommandResult:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandResult(2, "only custom modes are supported")
        mode = _MODE_OF.get((main, sub)) or _MODE_OF.get((main, 0))
        if mode is None:
            self.plant.fc.events.append(f"mode refused: PX4 mode {main}/{sub} not emulated")
            return CommandResult(2, "mode not emulated")
        return self.plant.fc.request_mode(mode, self.plant.time_s, self.plant.state.quat)

    def _on_set_mode(self, link, msg) -> None:
        if msg.target_system in (0, 1):
            custom = msg.custom_mode
            self._set_mode(msg.base_mode, (custom >> 16) & 0xFF, (custom >> 24) & 0xFF)

    def _send_autopilot_version(self, link) -> None:
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        link.mav.autopilot_version_send(caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)

    def _on_timesync(self, link, msg) -> None:
        if msg.tc1 == 0:
            link.mav.timesync_send(self.plant.time_us * 1000, msg.ts1)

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
        link.mav.param_value_send(param.name.encode(), self._param_value(param), mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), index)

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
        if not param.writable or not math.isfinite(value) or value < 0:
            self.plant.fc.events.append(f"param {param.name} refused: {'read-only' if not param.writable else 'bad value'}")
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
