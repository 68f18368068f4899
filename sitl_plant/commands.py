"""What the plant's flight controller makes of a command or a setpoint, from MAVLink's fields.

The one place where COMMAND_LONG's vehicle commands (ARM_DISARM, DO_SET_MODE, NAV_LAND),
SET_MODE, SET_ATTITUDE_TARGET and SET_ACTUATOR_CONTROL_TARGET meet the emulated
:class:`~sitl_plant.flight_controller.FlightController`; the MAVLink server and the in-process
link both call it, so a request flies the same way over a socket and in one process. Fields
arrive as MAVLink carries them (FRD body rates and torques, an NED <- FRD quaternion) and leave as
the flight controller's setpoints (FLU, ENU <- FLU). Pure: no I/O.

Unused COMMAND_LONG parameters may hold anything (MAVSDK sends NaN): :func:`whole` reads NaN or
inf as 0, as PX4 does.
"""

from __future__ import annotations

import math

import numpy as np

from ibvs_common.frames import frd_to_flu, quat_ned_frd_to_enu_flu
from ibvs_common.mavlink_io import NO_COMMAND_TYPE_MASK, mavutil
from sitl_plant.flight_controller import AttitudeSetpoint, CommandResult, RateSetpoint, Setpoint, TorqueSetpoint, UNSUPPORTED, DENIED
from sitl_plant.personality import Personality
from sitl_plant.plant import Plant

__all__ = ["VEHICLE_COMMANDS", "whole", "vehicle_command", "set_mode", "attitude_target", "actuator_controls"]

mav = mavutil.mavlink
VEHICLE_COMMANDS = frozenset({mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_LAND})
"""The COMMAND_LONG commands the flight controller answers (the rest are the link's: streams,
messages)."""
_FORCE_ARM = 21196


def whole(param: float) -> int:
    """A COMMAND_LONG parameter as a whole number (NaN or inf: 0)."""
    return int(round(param)) if math.isfinite(param) else 0


def set_mode(plant: Plant, personality: Personality, base_mode: int, main: int, sub: int) -> CommandResult:
    """DO_SET_MODE(``base_mode``, ``main``, ``sub``) in the personality's numbers."""
    if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return CommandResult(DENIED, "only custom modes are supported")
    mode = personality.mode_of(main, sub)
    if mode is None:
        plant.fc.events.append(f"mode refused: {personality.describe(main, sub)} not emulated")
        return CommandResult(DENIED, "mode not emulated")
    return plant.fc.request_mode(mode, plant.time_s, plant.state.quat)


def vehicle_command(plant: Plant, personality: Personality, command: int, params: tuple[float, ...]) -> CommandResult:
    """One of :data:`VEHICLE_COMMANDS` with its seven parameters."""
    if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
        return plant.fc.request_arm(whole(params[0]) == 1, force=whole(params[1]) == _FORCE_ARM, landed=plant.landed())
    if command == mav.MAV_CMD_DO_SET_MODE:
        return set_mode(plant, personality, whole(params[0]), whole(params[1]), whole(params[2]))
    if command == mav.MAV_CMD_NAV_LAND:
        return plant.fc.request_land(plant.state.quat)
    return CommandResult(UNSUPPORTED, f"command {command} unsupported")


class NoCommand:
    """A step's answer that commands nothing (``NO_COMMAND_TYPE_MASK``): no offboard signal either."""


NO_COMMAND = NoCommand()


def attitude_target(personality: Personality, type_mask: int, q_ned_frd, rates_frd_rad_s,
                    thrust: float) -> Setpoint | NoCommand | str:
    """SET_ATTITUDE_TARGET's fields as a setpoint, or why they are none: type_mask 128 body rates
    + thrust; 7 attitude + thrust; 0 attitude, body rates fed forward and thrust;
    ``NO_COMMAND_TYPE_MASK`` nothing (:data:`NO_COMMAND`)."""
    if type_mask & NO_COMMAND_TYPE_MASK == NO_COMMAND_TYPE_MASK:
        return NO_COMMAND
    roll, pitch, yaw = rates_frd_rad_s
    roll, pitch, yaw, thrust = float(roll), float(pitch), float(yaw), float(thrust)  # plain floats: the 250 Hz-1 kHz path
    finite = math.isfinite
    if not (finite(roll) and finite(pitch) and finite(yaw) and finite(thrust) and all(map(finite, q_ned_frd))):
        return "non-finite SET_ATTITUDE_TARGET"
    if type_mask & 128:
        if type_mask & 0b11 and personality.rates_need_roll_pitch:
            # PX4's mavlink_receiver takes body rates only with both the roll- and the pitch-rate
            # ignore bits clear; with the attitude ignored too, nothing is a setpoint
            return "SET_ATTITUDE_TARGET ignores the attitude and a roll or pitch rate: no setpoint (PX4's rule)"
        if type_mask & 0b100:
            yaw = 0.0  # the yaw rate ignored: none asked
        return RateSetpoint((roll, -pitch, -yaw), thrust)  # FRD -> FLU
    rates = np.array((roll, pitch, yaw))
    q = np.array(q_ned_frd, dtype=float)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        return "SET_ATTITUDE_TARGET quaternion not unit"
    feedforward = frd_to_flu(rates) if type_mask & 0b111 == 0 else None  # no rate ignored: rates fed forward
    return AttitudeSetpoint(quat_ned_frd_to_enu_flu(q / norm), float(thrust), feedforward)


def actuator_controls(group: int, controls) -> Setpoint | str:
    """SET_ACTUATOR_CONTROL_TARGET group 0 (roll, pitch, yaw torque FRD, thrust; normalized) as a
    setpoint, or why not."""
    if group != 0:
        return f"actuator control group unsupported: {group} (only 0)"
    values = np.array(controls[:4], dtype=float)
    if not np.all(np.isfinite(values)):
        return "non-finite SET_ACTUATOR_CONTROL_TARGET"
    return TorqueSetpoint(frd_to_flu(values[:3]), float(values[3]))
