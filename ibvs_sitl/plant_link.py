"""The companion's :class:`~companion.fcu_link.FcuLink` to the plant's core, in one process.

What ``sitl-plant``'s MAVLink server and the companion's MAVLink link do between them, without
the bytes: the companion's requests become the COMMAND_LONGs it would send
(:func:`companion.fcu_link.command_of`) and are handled by the plant's own command code
(:mod:`sitl_plant.commands`, the personality's mode numbers); its setpoints become
SET_ATTITUDE_TARGET's or SET_ACTUATOR_CONTROL_TARGET's fields (FRD) and are decoded as the
server decodes them; the plant's telemetry goes out on the server's stream table
(:class:`~sitl_plant.streams.Streams`: HEARTBEAT at 1 Hz and on request, ATTITUDE_QUATERNION and
HIGHRES_IMU at the IMU rate, the intervals a ``streams`` request asks) as the events the companion's
MAVLink link would make of them (heartbeats read with the companion's own
:class:`~companion.flight_stack.FlightStack`).

What differs from MAVLink: values keep float64 (no float32 rounding), the attitude and IMU are
FLU/ENU from the start, TIMESYNC answers at once (a loop latency of 0 in sim time), and the
heartbeat and status texts the companion sends go nowhere (counted).
"""

from __future__ import annotations

import math

from companion.fcu_link import (REQUEST_OF_COMMAND, STREAMED_MESSAGES, Attitude, CommandAck, FcuEvent, FrameAnnounced,
                                Heartbeat, LoopLatency, command_of, stream_interval_us)
from companion.control_step import ImuSample
from companion.flight_stack import STACKS
from companion.setpoints import RateCommand, TorqueCommand
from companion.supervisor import Request
from ibvs_common.mavlink_io import mavutil
from sitl_plant import commands
from sitl_plant.personality import personality_of
from sitl_plant.plant import Plant
from sitl_plant.streams import Streams

__all__ = ["PlantLink"]

mav = mavutil.mavlink
_NO_ATTITUDE = (1.0, 0.0, 0.0, 0.0)


class PlantLink:
    """:class:`~companion.fcu_link.FcuLink` over ``plant`` (its flight stack: ``[mavlink] autopilot``);
    ``stream_interval_us`` and ``control_rate_hz`` as in the companion's config."""

    def __init__(self, plant: Plant, stream_interval_us: int = -1, control_rate_hz: float = math.inf):
        self.plant = plant
        self.personality = personality_of(plant.config.mavlink.autopilot)
        self.stack = STACKS[self.personality.name]
        self.streams = Streams(plant.config.telemetry, plant.step_s, self.personality)
        self._stream_interval_us, self._control_rate_hz = stream_interval_us, control_rate_hz
        self._every, self._due_every = self._periods()
        self._pending: list[FcuEvent] = []
        self._last_imu: ImuSample | None = None
        self.refused: list[str] = []
        self.status_texts = 0

    def _periods(self) -> tuple[tuple[int, int, int], int]:
        """Steps between two HEARTBEATs, ATTITUDE_QUATERNIONs and HIGHRES_IMUs (0: off), as the
        stream table says, and the steps between two at which any is due (their gcd; 0: none):
        read once per change of the table, not at every step."""
        every = self.streams.every
        periods = every["HEARTBEAT"], every["ATTITUDE_QUATERNION"], every["HIGHRES_IMU"]
        return periods, math.gcd(*periods)

    # ---- the plant's side, once per physics step ------------------------------------------------
    def announce_frame(self, stamp_us: int) -> None:
        """CAMERA_TRIGGER of a frame exposed at ``stamp_us`` (sim time)."""
        self._pending.append(FrameAnnounced(stamp_us))

    def publish_step(self) -> bool:
        """The telemetry due at the plant's current step, in the server's order; True if it held an
        IMU sample (the companion answers it)."""
        p = self.plant
        k = p.k
        if not self._due_every or k % self._due_every:  # most steps: nothing due
            return False
        heartbeat, attitude, imu = self._every
        if heartbeat and k % heartbeat == 0:
            self._pending.append(self._heartbeat())
        if attitude and k % attitude == 0:
            self._pending.append(Attitude(p.reported_quat))
        if imu and k % imu == 0:
            imu = p.imu_sample
            self._last_imu = ImuSample(p.time_us, imu.gyro_rad_s, imu.accel_m_s2)
            self._pending.append(self._last_imu)
            return True
        return False

    def resend_imu(self) -> None:
        """The newest IMU sample again, as the lockstep server resends one it got no answer to."""
        if self._last_imu is not None:
            self._pending.append(self._last_imu)

    def _heartbeat(self) -> Heartbeat:
        fc = self.plant.fc
        return Heartbeat(self.stack.name, self.stack.is_offboard(self.personality.custom_mode[fc.mode]), fc.armed)

    # ---- FcuLink ---------------------------------------------------------------------------
    def send_no_setpoint(self, time_us: int) -> None:
        """Nothing commanded: the in-process loop steps on its own."""

    def send_setpoint(self, time_us: int, command: RateCommand | TorqueCommand) -> None:
        if isinstance(command, RateCommand):
            with_attitude = command.attitude_ned_frd is not None
            q = tuple(command.attitude_ned_frd) if with_attitude else _NO_ATTITUDE
            sp = commands.attitude_target(self.personality, 0 if with_attitude else 128, q, command.rates_frd_rad_s,
                                          command.thrust_norm)
        else:
            sp = commands.actuator_controls(0, (*command.torque_frd_norm, command.thrust_norm))
        if isinstance(sp, str):
            self.refused.append(sp)
            return
        self.plant.fc.on_setpoint(sp, self.plant.time_s)

    def send_request(self, request: Request) -> None:
        if request is Request.STREAMS:
            interval = stream_interval_us(self._stream_interval_us, self.stack, self._control_rate_hz)
            for message in STREAMED_MESSAGES if interval > 0 else ():
                self.streams.set_interval(message, interval)
            self._every, self._due_every = self._periods()
            return
        command, p1, p2 = command_of(request, self.stack)
        if command == mav.MAV_CMD_REQUEST_MESSAGE:  # REQUEST_MESSAGE HEARTBEAT: sent at once
            self._pending.append(self._heartbeat())
            return
        result = commands.vehicle_command(self.plant, self.personality, command, (p1, p2, 0, 0, 0, 0, 0))
        self._pending.append(CommandAck(REQUEST_OF_COMMAND[command], result.accepted, result.result))

    def send_heartbeat(self) -> None:
        pass  # the plant keeps no record of its companion's heartbeat

    def send_status(self, text: str) -> None:
        self.status_texts += 1

    def send_timesync(self, fc_time_ns: int) -> None:
        self._pending.append(LoopLatency(max(0.0, (self.plant.time_us * 1000 - fc_time_ns) * 1e-9)))

    def receive(self, timeout_s: float) -> list[FcuEvent]:
        """Every event since the last call (never waits: the loop steps the plant)."""
        events = self._pending
        if events:
            self._pending = []
        return events

    def reopen(self) -> None:
        pass

    def close(self) -> None:
        pass
