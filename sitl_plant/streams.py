"""Which telemetry a link streams and how often: the plant's stream table, per link.

Steps between two sends of each streamed message (sim time; 0: off), set from a
:class:`~sitl_plant.config.Telemetry` rate group and changed by a client's
SET_MESSAGE_INTERVAL (interval in us: > 0 sets it, at most once per physics step, -1 stops the
message, 0 restores the default), read back by GET_MESSAGE_INTERVAL, or set by ArduPilot's
REQUEST_DATA_STREAM. Pure: the MAVLink server and the in-process link keep one table each.
"""

from __future__ import annotations

import math

from ibvs_common.mavlink_io import mavutil
from sitl_plant.config import Telemetry
from sitl_plant.flight_controller import DENIED, CommandResult
from sitl_plant.personality import Personality

__all__ = ["STREAMS", "STREAM_NAMES", "Streams", "name_of_message"]

mav = mavutil.mavlink

STREAMS = (
    ("HEARTBEAT", "heartbeat"), ("SYSTEM_TIME", "heartbeat"), ("TIMESYNC", "heartbeat"), ("HOME_POSITION", "heartbeat"),
    ("SYS_STATUS", "status"), ("EXTENDED_SYS_STATE", "status"), ("GPS_RAW_INT", "status"),
    ("ATTITUDE", "attitude"), ("ATTITUDE_QUATERNION", "imu"), ("HIGHRES_IMU", "imu"),
    ("LOCAL_POSITION_NED", "position"), ("GLOBAL_POSITION_INT", "position"),
)
"""The streamed messages in the order a step sends them, each with its ``Telemetry`` rate group."""
STREAM_NAMES = frozenset(name for name, _ in STREAMS)
_GROUP = dict(STREAMS)
_DATA_STREAMS = {  # REQUEST_DATA_STREAM stream id -> the messages ArduPilot sends in it
    mav.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU",),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT"),
    mav.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    mav.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "HOME_POSITION"),
}


def name_of_message(message_id: int) -> str | None:
    """The MAVLink message name of ``message_id`` (None: no such message)."""
    cls = mav.mavlink_map.get(message_id)
    return cls.msgname if cls is not None else None


def _steps(rate_hz: float, step_s: float) -> int:
    return max(1, round(1.0 / (rate_hz * step_s)))


class Streams:
    """One link's stream table at the physics period ``step_s`` (s)."""

    def __init__(self, rates: Telemetry, step_s: float, personality: Personality):
        self.rates, self.step_s, self.personality = rates, step_s, personality
        unasked = personality.streams_unasked
        self.every = {name: self.default(name) if unasked or name == "HEARTBEAT" else 0 for name, _ in STREAMS}

    def default(self, name: str) -> int:
        """Steps between two ``name`` messages at the link's rates (ATTITUDE at most at the IMU rate)."""
        group, r = _GROUP[name], self.rates
        rate = getattr(r, f"{group}_rate_hz")
        return _steps(min(rate, r.imu_rate_hz) if group == "attitude" else rate, self.step_s)

    def due(self, name: str, k: int) -> bool:
        every = self.every[name]
        return bool(every) and k % every == 0

    def set_interval(self, message_id: int, interval_us: float) -> CommandResult:
        """SET_MESSAGE_INTERVAL (module docstring)."""
        name = name_of_message(message_id)
        if name not in STREAM_NAMES or not math.isfinite(interval_us):
            return CommandResult(DENIED, f"message {message_id} is not streamed")
        low = self.personality.min_interval_us
        if interval_us == -1:
            self.every[name] = 0
        elif interval_us == 0:
            self.every[name] = self.default(name)
        elif 0 < interval_us <= low:
            return CommandResult(DENIED, f"interval below {low} us (400 Hz loop)")
        elif interval_us > 0:
            self.every[name] = max(1, round(interval_us * 1e-6 / self.step_s))
        else:
            return CommandResult(DENIED, "interval must be > 0, 0 or -1")
        return CommandResult(0)

    def interval_us(self, message_id: int) -> int | None:
        """GET_MESSAGE_INTERVAL: the interval (us, -1 off), None if ``message_id`` is not streamed."""
        name = name_of_message(message_id)
        if name not in STREAM_NAMES:
            return None
        every = self.every[name]
        return round(every * self.step_s * 1e6) if every else -1

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool) -> None:
        """ArduPilot's REQUEST_DATA_STREAM: a group of messages at ``rate_hz`` (or off)."""
        if not self.personality.data_streams:
            return
        groups = _DATA_STREAMS.values() if stream_id == mav.MAV_DATA_STREAM_ALL else [_DATA_STREAMS.get(stream_id, ())]
        every = _steps(rate_hz, self.step_s) if start and rate_hz > 0 else 0
        for names in groups:
            for name in names:
                self.every[name] = every
