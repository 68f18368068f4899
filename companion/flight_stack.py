"""What differs between flight stacks for an offboard companion: the mode that takes attitude-rate
setpoints, how to ask for it, how the heartbeat shows it, and which streams must be asked for.

=============  ===============================  ===========================  ==================
stack          offboard mode                    DO_SET_MODE (param1, param2)  streams
=============  ===============================  ===========================  ==================
PX4            OFFBOARD: custom main mode 6     (1, 6)                       streamed unasked
               (HEARTBEAT.custom_mode bits
               16-23)
ArduPilot      GUIDED_NOGPS: custom mode 20     (1, 20)                      HEARTBEAT only until
(ArduCopter)   (HEARTBEAT.custom_mode = 20)                                  SET_MESSAGE_INTERVAL
=============  ===============================  ===========================  ==================

PX4's custom mode 6 is RTL on ArduCopter: sending PX4's request to ArduPilot asks it to fly home.
The heartbeat's ``autopilot`` field tells the stacks apart (MAV_AUTOPILOT_PX4 = 12,
MAV_AUTOPILOT_ARDUPILOTMEGA = 3). Pure data: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FlightStack", "PX4", "ARDUPILOT", "STACKS", "stack_of_autopilot"]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


@dataclass(frozen=True)
class FlightStack:
    """``set_mode``: DO_SET_MODE (param1 base mode, param2 custom mode) of the offboard mode;
    ``stream_interval_us``: the interval to ask HIGHRES_IMU and ATTITUDE_QUATERNION at by
    default (0: the stack streams them unasked)."""

    name: str
    offboard_mode: str
    set_mode: tuple[int, int]
    stream_interval_us: int

    def is_offboard(self, custom_mode: int) -> bool:
        """Whether HEARTBEAT.custom_mode says the offboard mode."""
        if self.name == "px4":
            return (custom_mode >> 16) & 0xFF == self.set_mode[1]
        return custom_mode == self.set_mode[1]


PX4 = FlightStack("px4", "OFFBOARD", (1, 6), 0)
ARDUPILOT = FlightStack("ardupilot", "GUIDED_NOGPS", (1, 20), 4000)
STACKS = {"px4": PX4, "ardupilot": ARDUPILOT}


def stack_of_autopilot(autopilot: int) -> FlightStack | None:
    """The stack of a HEARTBEAT.autopilot value, or None for one we do not fly."""
    return {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}.get(autopilot)
