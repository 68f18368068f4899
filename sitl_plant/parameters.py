"""The plant's parameters, as the MAVLink parameter protocol shows them: names, sections, bounds.

``FC_*`` and ``COM_OF_LOSS_T`` / ``MPC_LAND_SPEED`` are the emulated flight controller's
(writable within their bounds, as PX4 bounds its own); ``SIM_*`` describe the simulation (read
only); ``SIM_CAM_STALL_S`` is fault injection: setting it to S stops the camera for S seconds of
sim time. FC_TRQ_MAX_R/P/Y are the FRD roll/pitch/yaw torques (N m) of a normalized actuator
control of 1; FC_RATE_K_X/Y/Z the rate-loop gains (N m per rad/s, FLU axes: the same magnitudes in
FRD). Pure: the server encodes PARAM_VALUE from :func:`param_value`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from sitl_plant.flight_controller import FC_BOUNDS
from sitl_plant.plant import Plant

__all__ = ["Section", "Param", "PARAMS", "param_value", "find_param", "set_param"]


class Section(Enum):
    FC = "fc"          # the emulated flight controller's FcParams
    SIM = "sim"        # the simulation's own settings (read only)
    FAULT = "fault"    # fault injection


@dataclass(frozen=True)
class Param:
    name: str
    section: Section
    field: str
    index: int | None = None  # element of a tuple field
    writable: bool = True
    low: float = 0.0  # a PARAM_SET outside [low, high] is refused and the value kept
    high: float = math.inf


def _fc(name: str, field: str, index: int | None = None) -> Param:
    """A flight-controller parameter, with the bounds its config field has (FC_BOUNDS)."""
    low, high = FC_BOUNDS[field]
    return Param(name, Section.FC, field, index, low=low, high=high)


PARAMS = (
    _fc("FC_THR_MAX_N", "thrust_max_n"),
    *[_fc(f"FC_TRQ_MAX_{a}", "torque_max_nm", i) for i, a in enumerate("RPY")],
    *[_fc(f"FC_RATE_K_{a}", "rate_gain_nm_s", i) for i, a in enumerate("XYZ")],
    *[_fc(f"FC_ATT_K_{a}", "attitude_gain_1_s", i) for i, a in enumerate("XYZ")],
    _fc("COM_OF_LOSS_T", "offboard_loss_timeout_s"),
    _fc("MPC_LAND_SPEED", "land_speed_m_s"),
    Param("SIM_MASS_KG", Section.SIM, "mass_kg", writable=False),
    Param("SIM_STEP_S", Section.SIM, "step_s", writable=False),
    Param("SIM_IMU_RATE_HZ", Section.SIM, "imu_rate_hz", writable=False),
    Param("SIM_LOCKSTEP", Section.SIM, "lockstep", writable=False),
    Param("SIM_CAM_STALL_S", Section.FAULT, "camera_stall_s", high=600.0),
)


def param_value(plant: Plant, param: Param) -> float:
    """The parameter's current value as PARAM_VALUE carries it (float)."""
    if param.section is Section.FAULT:
        return max(0.0, plant.camera_stalled_until_s - plant.time_s)
    if param.section is Section.FC:
        value = getattr(plant.fc.params, param.field)
    else:
        c = plant.config
        value = {"mass_kg": c.vehicle.mass_kg, "step_s": plant.step_s, "imu_rate_hz": c.telemetry.imu_rate_hz,
                 "lockstep": 1.0 if c.clock.mode == "lockstep" else 0.0}[param.field]
    return float(value[param.index] if param.index is not None else value)


def find_param(name: bytes | str, index: int) -> int | None:
    """The index of the parameter named ``name``, or ``index`` when the name is empty."""
    name = (name.decode(errors="replace") if isinstance(name, bytes) else name).rstrip("\x00")
    if 0 <= index < len(PARAMS) and not name:
        return index
    for i, param in enumerate(PARAMS):
        if param.name == name:
            return i
    return None


def set_param(plant: Plant, param: Param, value: float) -> str | None:
    """PARAM_SET: apply ``value``; or why it is refused (the value kept)."""
    if not param.writable:
        return f"param {param.name} refused: read-only"
    if not (math.isfinite(value) and param.low <= value <= param.high):
        return f"param {param.name} refused: {value:g} outside [{param.low:g}, {param.high:g}]"
    if param.section is Section.FAULT:
        plant.stall_camera(value)
        return None
    fc_params = plant.fc.params
    if param.index is None:
        setattr(fc_params, param.field, value)
    else:
        items = list(getattr(fc_params, param.field))
        items[param.index] = value
        setattr(fc_params, param.field, tuple(items))
    return None
