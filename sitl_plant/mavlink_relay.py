"""The flight controller's companion link, passed through the plant so the plant can keep the
companion in its lockstep (``sitl-plant --physics-backend ardupilot-json --relay-fc URL
--relay-companion URL``).

A real flight controller in SITL (ArduPilot behind its JSON interface) runs in lockstep with the
plant's physics, but its MAVLink to the companion does not: the companion's setpoint for an IMU
sample reaches the flight controller after however many steps the host's load lets pass. Here
every message between the two goes through :class:`MavlinkRelay`, unchanged (pymavlink parses,
the bytes are forwarded as they came), and the plant holds its next physics answer until:

* at the start, once the flight controller's first HEARTBEAT has been relayed, the companion has
  asked for its streams (a SET_MESSAGE_INTERVAL relayed): the flight controller is paused at the
  same sim time in every run, whenever the companion came up, and its HEARTBEAT is sent to the
  companion again every 0.5 s meanwhile;
* in flight, the companion's answer to the newest relayed HIGHRES_IMU sample (a SET_ATTITUDE_TARGET
  or SET_ACTUATOR_CONTROL_TARGET stamped with its time) has been relayed to the flight controller.

The flight controller waits for the physics, so the setpoint is in its socket before it runs
another step. Bad data (a broken frame, a bad CRC) is not forwarded: counted, logged once. The companion's no-command answers (``NO_COMMAND_TYPE_MASK``: it has nothing to
command yet) are taken as answers and not forwarded. Each frame the plant publishes is announced
to the companion with a CAMERA_TRIGGER from the flight controller's autopilot component, as a
flight controller that triggers the camera sends it, so the companion's lockstep frame wait
applies. A wait longer than ``timeout_s`` (wall; at the start ``start_timeout_s``, as a companion
takes seconds to come up) stops waiting until the companion answers again (logged): a companion
that stopped or landed must not stall the flight controller.

With ``samples_from_plant`` (PX4, :mod:`sitl_plant.px4_hil_backend`) the companion's IMU and
attitude come from the plant, not from the flight controller: PX4's ``mavlink`` module streams at
the wall clock, not in its lockstep, so which 4 ms step a streamed sample belongs to, and whether
a step has one at all, is a race (docs/px4.md). The plant sends the companion HIGHRES_IMU and
ATTITUDE_QUATERNION of each step (:meth:`MavlinkRelay.give_sample`), the flight controller's own
are not forwarded, and the companion's SET_MESSAGE_INTERVAL for them is acknowledged here. Once
the companion's answer has been forwarded, a TIMESYNC request goes to the flight controller and
the step is held until its reply: the flight controller handles one link's messages in order, so
the reply proves the setpoint has been taken before the next step's sensors.
"""

from __future__ import annotations

import logging
import select
import time

from ibvs_common import mavlink_fastpath
from ibvs_common.mavlink_io import NO_COMMAND_TYPE_MASK, bad_data_reason, mavutil, open_link

__all__ = ["MavlinkRelay"]

log = logging.getLogger("sitl_plant.relay")
mav = mavutil.mavlink
_AUTOPILOT = (1, 1)
"""The flight controller's system and component: the frames' CAMERA_TRIGGER comes from it."""
_BRIDGE = (1, mav.MAV_COMP_ID_UDP_BRIDGE)
"""The relay's own ids for its TIMESYNC barrier to the flight controller (PX4 refuses commands from its own ids)."""
_PLANT_STREAMS = (mav.MAVLINK_MSG_ID_HIGHRES_IMU, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
"""With ``samples_from_plant``: the messages the plant sends the companion instead of the flight controller."""
_HEARTBEAT_AGAIN_S = 0.5
"""While the flight controller is held for the companion to come up, its newest HEARTBEAT is sent
to the companion again this often (wall s)."""


class MavlinkRelay:
    """The flight controller's link (``fc_url``, e.g. ``udpin:127.0.0.1:P`` that ArduPilot's
    ``--serial0 udpclient:`` sends to) and the companion's (``companion_url``), joined."""

    def __init__(self, fc_url: str, companion_url: str, timeout_s: float, start_timeout_s: float = 60.0,
                 samples_from_plant: bool = False):
        self.samples_from_plant = samples_from_plant
        self.fc = open_link(fc_url, *_BRIDGE)
        self.companion = open_link(companion_url, *_AUTOPILOT)
        self.timeout_s, self.start_timeout_s = timeout_s, start_timeout_s
        self.fc_heard = False  # a HEARTBEAT of the flight controller relayed
        self._heartbeat = b""  # the newest, as it came
        self.streams_asked = False
        self.imu_ms: int | None = None  # the newest relayed HIGHRES_IMU sample (FC ms)
        self.answered_ms: int | None = None  # the newest relayed answer's stamp (FC ms)
        self.relayed = {"to_companion": 0, "to_fc": 0, "no_command": 0, "bad_data": 0,  # bad data: not forwarded
                        "replaced": 0, "barriers": 0}  # the FC's samples the plant's replace; TIMESYNC barriers
        self._barrier_due = False  # an answer went to the flight controller since the last barrier
        self._barrier_ts1: int | None = None  # the barrier request awaiting its reply (negative: never the companion's)
        self.waits = 0
        self.waited_s = 0.0
        self.free = False  # the companion stopped answering: not waited for until it answers again

    def close(self) -> None:
        self.fc.close()
        self.companion.close()

    def _fds(self) -> list:
        return [fd for fd in (getattr(self.fc, "fd", None), getattr(self.companion, "fd", None)) if fd is not None]

    def poll(self) -> None:
        """Forward whatever has arrived on both links."""
        for kind, msg in self._arrived(self.fc, "the flight controller"):
            if kind in ("HIGHRES_IMU", "ATTITUDE_QUATERNION") and self.samples_from_plant:
                self.relayed["replaced"] += 1
                continue
            if kind == "HIGHRES_IMU":
                self.imu_ms = int(msg.time_usec) // 1000
            elif kind == "HEARTBEAT":
                self.fc_heard, self._heartbeat = True, msg.get_msgbuf()
            elif kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 < 0:  # the reply to a barrier
                if msg.ts1 == self._barrier_ts1:
                    self._barrier_ts1 = None
                continue
            self.companion.write(msg.get_msgbuf())
            self.relayed["to_companion"] += 1
        for kind, msg in self._arrived(self.companion, "the companion"):
            if kind == "SET_ATTITUDE_TARGET":
                self._answered(int(msg.time_boot_ms))
                if msg.type_mask & NO_COMMAND_TYPE_MASK == NO_COMMAND_TYPE_MASK:
                    self.relayed["no_command"] += 1
                    continue  # the lockstep's own answer: nothing for the flight controller
                self._barrier_due = self.samples_from_plant
            elif kind == "SET_ACTUATOR_CONTROL_TARGET":
                self._answered(int(msg.time_usec) // 1000)
                self._barrier_due = self.samples_from_plant
            elif kind == "COMMAND_LONG" and msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.streams_asked = True
                if self.samples_from_plant and int(msg.param1) in _PLANT_STREAMS:
                    self.companion.mav.command_ack_send(msg.command, mav.MAV_RESULT_ACCEPTED, 0, 0,
                                                        msg.get_srcSystem(), msg.get_srcComponent())
                    continue  # the plant sends these
            self.fc.write(msg.get_msgbuf())
            self.relayed["to_fc"] += 1

    def _arrived(self, link, source: str):
        """(type, message) of each message waiting on ``link``; bad data counted, logged once, left out."""
        for msg in mavlink_fastpath.messages(link):
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self._bad(msg, source)
            else:
                yield kind, msg

    def _bad(self, msg, source: str) -> None:
        self.relayed["bad_data"] += 1
        if self.relayed["bad_data"] == 1:
            log.warning("relay: bad data from %s not forwarded (%s; counted, logged once)", source,
                        bad_data_reason(str(getattr(msg, "reason", ""))))

    def _answered(self, stamp_ms: int) -> None:
        if self.answered_ms is None or stamp_ms > self.answered_ms:
            self.answered_ms = stamp_ms
        if self.free:
            log.info("relay: the companion answers again (sample of %d ms): waiting for it again", stamp_ms)
            self.free = False

    def give_sample(self, time_ms: int, messages) -> None:
        """With ``samples_from_plant``: the step's IMU sample and attitude, ``messages`` as
        (pymavlink send method, arguments) from the flight controller's ids, to the companion;
        stamped ``time_ms`` (FC clock), the stamp its answer carries. Not before it asked for them;
        still while it is not waited for (``free``), as its answer to one makes it waited for again."""
        if not self.streams_asked:
            return
        for method, args in messages:
            mavlink_fastpath.send_named(self.companion, method, args)
        self.imu_ms = time_ms

    def announce_frame(self, time_us: int, seq: int) -> None:
        """A CAMERA_TRIGGER for the frame exposed at ``time_us`` (FC clock), to the companion."""
        mavlink_fastpath.send(self.companion, mav.MAVLINK_MSG_ID_CAMERA_TRIGGER, time_us, seq)

    def _settled(self) -> bool:
        if not self.fc_heard:
            return True  # the flight controller boots: the companion cannot have heard it yet
        if not self.streams_asked:
            return False
        answered = self.imu_ms is None or (self.answered_ms is not None and self.answered_ms >= self.imu_ms)
        return answered and self._barrier_passed()

    def _barrier_passed(self) -> bool:
        """Whether the flight controller has replied to a TIMESYNC sent after the newest answer
        forwarded to it (sends that request when due)."""
        if self._barrier_due:
            self._barrier_due = False
            self.relayed["barriers"] += 1
            self._barrier_ts1 = -self.relayed["barriers"]
            self.fc.mav.timesync_send(0, self._barrier_ts1)
        return self._barrier_ts1 is None

    def hold(self, meanwhile=lambda: None) -> None:
        """Forward until the companion has answered what it was sent (the module docstring), or
        ``timeout_s`` (wall) has passed; while the companion comes up, ``meanwhile()`` every 0.5 s
        (the plant publishes its truth again: the run's observer starts the companion once it sees it)."""
        self.poll()
        if self.free or self._settled():
            return
        begin = time.perf_counter()
        started = self.streams_asked
        timeout_s = self.timeout_s if started else self.start_timeout_s
        deadline = begin + timeout_s
        fds = self._fds()
        heartbeat_at = begin + _HEARTBEAT_AGAIN_S
        while not self._settled():
            now = time.perf_counter()
            if not self.streams_asked and now >= heartbeat_at:  # a companion that starts now must hear it
                self.companion.write(self._heartbeat)
                meanwhile()
                heartbeat_at = now + _HEARTBEAT_AGAIN_S
            remaining = deadline - now
            if remaining <= 0:
                what = ("its stream request" if not self.streams_asked
                        else f"the flight controller's TIMESYNC reply after the answer to {self.imu_ms} ms"
                        if self._barrier_ts1 is not None else f"its answer to the IMU sample of {self.imu_ms} ms")
                log.warning("relay: waited %g s for %s: not waiting for the companion until it answers again",
                            timeout_s, what)
                self.free, self._barrier_ts1 = True, None
                self.streams_asked = True  # a companion that asks for nothing is not waited for again
                break
            select.select(fds, [], [], min(remaining, _HEARTBEAT_AGAIN_S))
            self.poll()
        if not started:
            log.info("relay: the companion asked for its streams after %.2f s (wall); the flight controller waited",
                     time.perf_counter() - begin)
        self.waits += 1
        self.waited_s += time.perf_counter() - begin
