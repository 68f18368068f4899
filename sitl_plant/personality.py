"""The flight stack the plant plays (PX4 or ArduCopter), as data: modes, their MAVLink numbers,
the stream and setpoint rules that differ between the two.

Each emulated :class:`~sitl_plant.flight_controller.Mode` has the stack's HEARTBEAT
``custom_mode`` number and the DO_SET_MODE parameters that ask for it:

* PX4: ``custom_mode = main << 16 | sub << 24`` (:data:`~sitl_plant.flight_controller.PX4_MAIN_MODE`),
  DO_SET_MODE(1, main, sub), SET_MODE's ``custom_mode`` split the same way; every stream at its
  configured rate from the start; body rates taken only with the roll- and pitch-rate ignore bits
  clear (PX4's ``mavlink_receiver``).
* ArduCopter: STABILIZE 0, GUIDED_NOGPS 20 (the offboard mode), LAND 9, others refused (RTL 6
  among them); DO_SET_MODE(1, mode number); no stream but HEARTBEAT until a client asks
  (SET_MESSAGE_INTERVAL above 2500 us, its 400 Hz loop, or REQUEST_DATA_STREAM); GUIDED_NOGPS's
  offboard rules (no stream needed, a 3 s target loss holds level: GUID_TIMEOUT).

Pure data and small lookups over it: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from ibvs_common.mavlink_io import mavutil, px4_custom_mode
from sitl_plant.flight_controller import PX4_MAIN_MODE, Mode

__all__ = ["Personality", "PX4", "ARDUCOPTER", "PERSONALITIES", "personality_of"]

mav = mavutil.mavlink


@dataclass(frozen=True)
class Personality:
    """One flight stack's numbers and rules (module docstring)."""

    name: str
    label: str
    autopilot: int
    """HEARTBEAT ``autopilot`` (MAV_AUTOPILOT_*)."""
    custom_mode: Mapping[Mode, int]
    """HEARTBEAT ``custom_mode`` of each emulated mode."""
    mode_of_command: Mapping[tuple[int, int], Mode]
    """DO_SET_MODE (param2, param3) -> mode; a (main, 0) entry also takes any sub mode."""
    split_set_mode: bool
    """SET_MODE's ``custom_mode`` is PX4's main << 16 | sub << 24 (else ArduPilot's mode number)."""
    streams_unasked: bool
    """Every stream runs from the start (else only HEARTBEAT until a client asks)."""
    min_interval_us: int = 0
    """A SET_MESSAGE_INTERVAL at or below this (us) is refused (0: any)."""
    rates_need_roll_pitch: bool = False
    """Body rates are a setpoint only with the roll- and pitch-rate ignore bits clear."""
    data_streams: bool = False
    """REQUEST_DATA_STREAM (ArduPilot's older stream request) is honoured."""
    fc_rules: Mapping[str, object] = field(default_factory=dict)
    """The emulated flight controller's settings this stack fixes (``[flight_controller]`` keys)."""

    def mode_of(self, main: int, sub: int) -> Mode | None:
        """The mode DO_SET_MODE(custom, ``main``, ``sub``) asks for, None if not emulated."""
        return self.mode_of_command.get((main, sub)) or self.mode_of_command.get((main, 0))

    def set_mode_params(self, custom_mode: int) -> tuple[int, int]:
        """SET_MODE's ``custom_mode`` as DO_SET_MODE's (main, sub)."""
        return ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF) if self.split_set_mode else (custom_mode, 0)

    def describe(self, main: int, sub: int) -> str:
        return f"{self.label} mode {main}/{sub}" if self.split_set_mode else f"{self.label} mode {main}"


PX4 = Personality(
    name="px4", label="PX4", autopilot=mav.MAV_AUTOPILOT_PX4,
    custom_mode=MappingProxyType({mode: px4_custom_mode(*numbers) for mode, numbers in PX4_MAIN_MODE.items()}),
    mode_of_command=MappingProxyType({numbers: mode for mode, numbers in PX4_MAIN_MODE.items()}),
    split_set_mode=True, streams_unasked=True, rates_need_roll_pitch=True,
)
_ARDUCOPTER_MODE = {Mode.STABILIZED: 0, Mode.OFFBOARD: 20, Mode.AUTO_LAND: 9}
ARDUCOPTER = Personality(
    name="ardupilot", label="ArduCopter", autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    custom_mode=MappingProxyType(_ARDUCOPTER_MODE),
    mode_of_command=MappingProxyType({(number, 0): mode for mode, number in _ARDUCOPTER_MODE.items()}),
    split_set_mode=False, streams_unasked=False, min_interval_us=2500, data_streams=True,
    fc_rules=MappingProxyType({"offboard_needs_stream": False, "offboard_loss_action": "level", "offboard_loss_timeout_s": 3.0}),
)
PERSONALITIES = MappingProxyType({p.name: p for p in (PX4, ARDUCOPTER)})


def personality_of(autopilot: str) -> Personality:
    """The personality of ``[mavlink] autopilot`` (``px4`` or ``ardupilot``)."""
    try:
        return PERSONALITIES[autopilot]
    except KeyError:
        raise ValueError(f"unknown autopilot {autopilot!r}: one of {', '.join(PERSONALITIES)}") from None
