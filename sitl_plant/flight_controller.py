"""The emulated flight controller of the plant: modes, arming, offboard rules, inner loops.

Pure logic, no I/O: the MAVLink adapter turns messages into calls here and
sends back what it returns. Frames: body FLU, world ENU (z up); setpoints
arrive already converted from FRD/NED by the adapter.

Modes (PX4's custom-mode numbers, so a companion uses the same requests for
this plant and for PX4): STABILIZED (main 7, the start mode; armed it holds
level with a vertical-speed-zero thrust loop), OFFBOARD (main 6), AUTO_LAND
(main 4, sub 6; also the failsafe).

Actuation models, so a companion can invert them exactly:

* thrust: ``T = thrust_norm * thrust_max_n`` (N), ``thrust_norm`` in [0, 1];
* rate loop (body rates + thrust): ``tau = rate_gain (rate_sp - gyro)`` per
  FLU axis (N m), with ``gyro`` the rate sent in that step's HIGHRES_IMU. A
  torque ``tau`` is therefore flown exactly by ``rate_sp = gyro + tau / rate_gain``.
  The default gain, 1.5 N m s/rad on every axis, is eq. 56's damping ``gamma``
  of the shipped cases: the companion's gyro then cancels out of that mapping,
  and this loop flies the damping on its own newest gyro between two setpoints
  (a weaker loop under setpoints held for 4 ms turns the law's ``-gamma omega``
  on a stale ``omega`` into a 125 Hz torque oscillation, see docs/performance.md);
* attitude + thrust: ``rate_sp = attitude_gain * e`` (1/s) with ``e`` the
  rotation vector from the attitude to the setpoint (body), then the rate loop;
* direct torque (SET_ACTUATOR_CONTROL_TARGET group 0): ``tau = u * torque_max_nm``
  per axis (FLU; ``torque_max_nm`` holds the roll, pitch, yaw magnitudes), ``u``
  in [-1, 1].

Offboard rules (PX4's, as its commander's ``offboardCheck.cpp`` has them and real PX4 SITL of
upstream main, post-v1.18, showed them): OFFBOARD is not entered unless the last setpoint is newer
than ``offboard_loss_timeout_s`` (COM_OF_LOSS_T; no minimum stream length: one setpoint just
before the request is enough, as MAVSDK's examples send it), yet the request is answered ACCEPTED
all the same (PX4 does; only the heartbeat tells whether the mode changed) with a STATUSTEXT saying
why; setpoints move nothing
while disarmed; in OFFBOARD, no setpoint for ``offboard_loss_timeout_s`` is a failsafe: AUTO_RTL
(PX4's action with no RC; real PX4 switched ~1.8 s after the last setpoint, with COM_OF_LOSS_T
1 s), ``offboard_loss_action = "land"``: AUTO_LAND. The emulation has no position control, so RTL
is flown as the landing is: level, descending at ``land_speed_m_s``, disarmed on touchdown; the
heartbeat shows PX4's AUTO.RTL. ArduCopter's GUIDED_NOGPS rules
(``offboard_needs_stream = False``, ``offboard_loss_action = "level"``): the
mode is granted with no stream, and after ``offboard_loss_timeout_s``
(GUID_TIMEOUT, 3 s) without a target the vehicle holds level at zero climb
rate, still in the mode, until targets resume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from ibvs_common.frames import floats, quat_multiply, quat_from_euler, yaw_of, quat_to_matrix

__all__ = [
    "Mode",
    "FcParams",
    "RateSetpoint",
    "AttitudeSetpoint",
    "TorqueSetpoint",
    "CommandResult",
    "FlightController",
    "PX4_MAIN_MODE",
    "FC_BOUNDS",
    "DESCENDING_MODES",
]


class Mode(Enum):
    STABILIZED = "STABILIZED"
    OFFBOARD = "OFFBOARD"
    AUTO_LAND = "AUTO_LAND"
    AUTO_RTL = "AUTO_RTL"


DESCENDING_MODES = (Mode.AUTO_LAND, Mode.AUTO_RTL)
"""The modes the emulation flies as a level descent at ``land_speed_m_s``."""

PX4_MAIN_MODE = {Mode.STABILIZED: (7, 0), Mode.OFFBOARD: (6, 0), Mode.AUTO_LAND: (4, 6), Mode.AUTO_RTL: (4, 5)}
"""PX4 custom mode (main, sub) of each mode; custom_mode = main << 16 | sub << 24."""


@dataclass
class FcParams:
    """Flight-controller parameters (mutable: the MAVLink parameter protocol sets them), each
    within :data:`FC_BOUNDS` (checked on construction, and by the parameter protocol on a set)."""

    thrust_max_n: float = 24.0
    torque_max_nm: tuple[float, float, float] = (2.0, 2.0, 0.5)
    rate_gain_nm_s: tuple[float, float, float] = (1.5, 1.5, 1.5)
    attitude_gain_1_s: tuple[float, float, float] = (6.0, 6.0, 3.0)
    vz_gain_1_s: float = 3.0
    vz_integral_1_s2: float = 2.0
    land_speed_m_s: float = 0.5
    offboard_loss_timeout_s: float = 1.0
    offboard_needs_stream: bool = True
    offboard_loss_action: str = "rtl"
    mass_kg: float = 0.9
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        for name, (low, high) in FC_BOUNDS.items():
            value = getattr(self, name)
            for v in value if isinstance(value, tuple) else (value,):
                if not (math.isfinite(v) and low <= v <= high):
                    raise ValueError(f"{name} must be finite and in [{low:g}, {high:g}], got {v!r}")
        if self.offboard_loss_action not in ("rtl", "land", "level"):
            raise ValueError("offboard_loss_action must be rtl, land or level")


FC_BOUNDS = {
    "thrust_max_n": (1.0, 500.0),
    "torque_max_nm": (0.001, 100.0),
    "rate_gain_nm_s": (0.001, 100.0),
    "attitude_gain_1_s": (0.0, 100.0),
    "vz_gain_1_s": (0.0, 100.0),
    "vz_integral_1_s2": (0.0, 100.0),
    "land_speed_m_s": (0.1, 5.0),
    "offboard_loss_timeout_s": (0.1, 60.0),  # PX4's COM_OF_LOSS_T: 0-60 s
    "mass_kg": (0.01, 1000.0),
    "gravity_m_s2": (0.1, 100.0),
}
"""The range (low, high) of every numeric :class:`FcParams` field (per element for a tuple)."""


@dataclass(frozen=True)
class RateSetpoint:
    """Body rates (rad/s, FLU) and normalized thrust [0, 1]."""

    rates_flu_rad_s: tuple[float, float, float]
    thrust_norm: float


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Attitude (w, x, y, z; FLU -> ENU) and normalized thrust [0, 1]; optionally body rates
    (rad/s, FLU) fed forward: ``rate_sp = rates + attitude_gain * e`` (SET_ATTITUDE_TARGET with
    neither the attitude nor the rates ignored, as ArduCopter's GUIDED flies it)."""

    quat_enu_flu: np.ndarray
    thrust_norm: float
    rates_flu_rad_s: np.ndarray | None = None


@dataclass(frozen=True)
class TorqueSetpoint:
    """Normalized torque [-1, 1] about the body FLU axes (roll, pitch, yaw) and normalized thrust [0, 1]."""

    torque_flu_norm: np.ndarray
    thrust_norm: float


Setpoint = RateSetpoint | AttitudeSetpoint | TorqueSetpoint


@dataclass(frozen=True)
class CommandResult:
    """MAVLink MAV_RESULT (0 accepted, 1 temporarily rejected, 2 denied, 3 unsupported) and why."""

    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == 0


ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


@dataclass
class FlightController:
    """Mode machine and inner loops; ``events`` collects STATUSTEXT lines for the adapter to send."""

    params: FcParams = field(default_factory=FcParams)
    armed: bool = False
    mode: Mode = Mode.STABILIZED
    events: list[str] = field(default_factory=list)
    setpoint: Setpoint | None = None
    last_setpoint_s: float = -math.inf
    setpoints_received: int = 0
    setpoints_ignored_disarmed: int = 0
    failsafe_count: int = 0
    _vz_integral: float = 0.0
    _hold_yaw: float = 0.0
    _holding_level: bool = False

    # ---- inputs -----------------------------------------------------------------
    def on_setpoint(self, setpoint: Setpoint, now_s: float) -> None:
        """Record a setpoint (and the stream it belongs to)."""
        self.last_setpoint_s = now_s
        self.setpoint = setpoint
        self.setpoints_received += 1
        if not self.armed:
            self.setpoints_ignored_disarmed += 1

    def setpoint_recent(self, now_s: float) -> bool:
        """True if the last setpoint is newer than ``offboard_loss_timeout_s``: PX4's condition for
        OFFBOARD (``offboardCheck.cpp``: the last offboard_control_mode within COM_OF_LOSS_T)."""
        return now_s - self.last_setpoint_s < self.params.offboard_loss_timeout_s

    def request_mode(self, mode: Mode, now_s: float, quat: np.ndarray) -> CommandResult:
        if mode == Mode.OFFBOARD and self.params.offboard_needs_stream and not self.setpoint_recent(now_s):
            reason = f"offboard refused: no setpoint in the last {self.params.offboard_loss_timeout_s:g} s"
            self.events.append(reason)
            return CommandResult(ACCEPTED, reason)  # as PX4: acknowledged, the mode unchanged
        self._set_mode(mode, quat)
        return CommandResult(ACCEPTED)

    def request_arm(self, arm: bool, force: bool, landed: bool) -> CommandResult:
        if arm == self.armed:
            return CommandResult(ACCEPTED)
        if arm:
            if self.mode in DESCENDING_MODES and not landed:
                return self._deny("arming refused: landing in progress")
            self.armed = True
            self._vz_integral = 0.0
            self.events.append("armed")
            return CommandResult(ACCEPTED)
        if not landed and not force:
            return self._deny("disarm refused: in air (force with param2 = 21196)")
        self.disarm("disarmed by command")
        return CommandResult(ACCEPTED)

    def request_land(self, quat: np.ndarray) -> CommandResult:
        if not self.armed:
            return self._deny("land refused: not armed")
        self._set_mode(Mode.AUTO_LAND, quat)
        return CommandResult(ACCEPTED)

    def disarm(self, why: str) -> None:
        if self.armed:
            self.armed = False
            self.events.append(why)

    # ---- the 1 kHz update -------------------------------------------------------
    def update(self, now_s: float, quat: np.ndarray, gyro_flu: np.ndarray, velocity_enu: np.ndarray,
               dt_s: float) -> tuple[float, tuple[float, float, float]]:
        """Thrust (N, +z body) and torque (N m, FLU; 3 floats) for this step; runs the failsafe checks."""
        if not self.armed:
            return 0.0, (0.0, 0.0, 0.0)
        p = self.params
        lost = self.mode == Mode.OFFBOARD and now_s - self.last_setpoint_s > p.offboard_loss_timeout_s
        if lost and p.offboard_loss_action in ("rtl", "land"):
            self.failsafe_count += 1
            rtl = p.offboard_loss_action == "rtl"
            self.events.append(f"failsafe: offboard setpoints lost for {p.offboard_loss_timeout_s:g} s, "
                               + ("returning (RTL, flown as a level descent)" if rtl else "landing"))
            self._set_mode(Mode.AUTO_RTL if rtl else Mode.AUTO_LAND, quat)
        elif lost and not self._holding_level:
            self.failsafe_count += 1
            self._holding_level, self._hold_yaw = True, yaw_of(quat)
            self.events.append(f"failsafe: no target for {p.offboard_loss_timeout_s:g} s, holding level")
        elif not lost and self._holding_level:
            self._holding_level = False
            self.events.append("targets resumed")
        if self.mode == Mode.OFFBOARD and self.setpoint is not None and not self._holding_level:
            return self._offboard(quat, gyro_flu)
        target_vz = -p.land_speed_m_s if self.mode in DESCENDING_MODES else 0.0
        return self._level_with_vertical_speed(quat, gyro_flu, velocity_enu, target_vz, dt_s)

    # ---- inner loops -------------------------------------------------------------
    def rate_loop(self, rates_sp_flu: np.ndarray, gyro_flu: np.ndarray) -> tuple[float, float, float]:
        """tau = rate_gain (rate_sp - gyro) (N m, FLU), in plain floats (numpy on 3-vectors costs more)."""
        kx, ky, kz = self.params.rate_gain_nm_s
        sx, sy, sz = floats(rates_sp_flu)
        gx, gy, gz = floats(gyro_flu)
        return kx * (sx - gx), ky * (sy - gy), kz * (sz - gz)

    def attitude_loop(self, quat: np.ndarray, quat_sp: np.ndarray) -> np.ndarray:
        """Body-rate setpoint (rad/s, FLU) turning ``quat`` toward ``quat_sp``."""
        conj = np.array([quat[0], -quat[1], -quat[2], -quat[3]])
        err = quat_multiply(conj, quat_sp)
        if err[0] < 0:
            err = -err
        vec = err[1:]
        s = math.sqrt(float(vec @ vec))
        rotvec = np.zeros(3) if s < 1e-12 else vec * (2 * math.atan2(s, err[0]) / s)
        return np.asarray(self.params.attitude_gain_1_s) * rotvec

    def _offboard(self, quat: np.ndarray, gyro_flu: np.ndarray) -> tuple[float, tuple[float, float, float]]:
        p, sp = self.params, self.setpoint
        thrust = min(max(sp.thrust_norm, 0.0), 1.0) * p.thrust_max_n
        if isinstance(sp, RateSetpoint):
            return thrust, self.rate_loop(sp.rates_flu_rad_s, gyro_flu)
        if isinstance(sp, AttitudeSetpoint):
            rates_sp = self.attitude_loop(quat, sp.quat_enu_flu)
            if sp.rates_flu_rad_s is not None:
                rates_sp = rates_sp + sp.rates_flu_rad_s
            return thrust, self.rate_loop(rates_sp, gyro_flu)
        (ux, uy, uz), (mx, my, mz) = floats(sp.torque_flu_norm), p.torque_max_nm  # floats: np.clip costs 3 us
        return thrust, (min(max(ux, -1.0), 1.0) * mx, min(max(uy, -1.0), 1.0) * my, min(max(uz, -1.0), 1.0) * mz)

    def _level_with_vertical_speed(self, quat, gyro_flu, velocity_enu, target_vz, dt_s) -> tuple[float, tuple[float, float, float]]:
        p = self.params
        err = target_vz - float(velocity_enu[2])
        self._vz_integral = min(max(self._vz_integral + err * dt_s, -5.0), 5.0)
        accel = p.vz_gain_1_s * err + p.vz_integral_1_s2 * self._vz_integral
        cos_tilt = max(float(quat_to_matrix(quat)[2, 2]), 0.3)
        thrust = p.mass_kg * (p.gravity_m_s2 + accel) / cos_tilt
        thrust = min(max(thrust, 0.0), p.thrust_max_n)
        level = quat_from_euler(0.0, 0.0, self._hold_yaw)
        return thrust, self.rate_loop(self.attitude_loop(quat, level), gyro_flu)

    def _set_mode(self, mode: Mode, quat: np.ndarray) -> None:
        if mode != self.mode:
            self.events.append(f"mode {self.mode.value} -> {mode.value}")
            self.mode = mode
        self._hold_yaw = yaw_of(quat)
        self._vz_integral = 0.0
        self._holding_level = False

    def _deny(self, reason: str) -> CommandResult:
        self.events.append(reason)
        return CommandResult(DENIED, reason)
