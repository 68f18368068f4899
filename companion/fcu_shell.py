"""The daemon's flight-controller shell: FCU events into the control step, its decisions out on
an :class:`~companion.fcu_link.FcuLink`, and the periodic duties between events.

The same object flies the two-process run (``ibvs-companion`` over MAVLink, :meth:`FcuShell.serve`
on the wall clock) and the in-process run (``ibvs_sitl.closed_loop`` drives :meth:`handle` and
:meth:`tick` with sim time over an in-process link), so everything here happens in both:

* each IMU sample is answered with one setpoint stamped with its time (in lockstep, before the
  flight, a sample with no setpoint, e.g. before the landmarks are found, with a message that
  commands nothing, so the plant's clock goes on); a sample sent again
  (lockstep: it or our answer was lost) is answered with the same setpoint; samples faster than
  ``clock.control_rate_hz`` are dropped (not in lockstep, where the FC streams at that rate);
* in lockstep, a sample at or after an announced frame (CAMERA_TRIGGER) waits until that frame is
  processed (at most ``clock.frame_wait_s`` once per frame);
* the streams are asked for on the first heartbeat, and again when the FCU is heard but its IMU
  stream is silent (a restarted FCU forgets them);
* TIMESYNC every 0.5 s stamped with our monotonic clock and remembered with the newest IMU stamp:
  the loop latency and its failsafe, and the FC's clock against ours (:mod:`companion.clock_sync`);
* the FCU timeout, and reopening the link while it stays silent;
* state changes logged and sent as STATUSTEXT; problems counted and logged once.

Frames come from a :class:`~companion.feature_store.FeatureStore` filled by the camera half of
the daemon (or by the in-process loop). Times passed in are wall seconds (monotonic) in the
daemon, sim seconds in process.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from companion.config import CompanionConfig
from companion.control_step import ControlStep, ImuSample, StepResult
from companion.feature_store import FeatureStore
from companion.fcu_link import Attitude, BadInput, ClockSample, CommandAck, FcuLink, FrameAnnounced, Heartbeat, LoopLatency
from companion.supervisor import Request, State
from ibvs_common.health import StatusFile
from ibvs_common.logs import OnceLog, log_event, reason_key
from ibvs_common.process import StopFlag

__all__ = ["FcuShell"]

log = logging.getLogger("ibvs_companion")
_HEARTBEAT_PERIOD_S = 1.0
_IMU_SILENT_S = 1.0
_REPORT_PERIOD_S = 5.0
_RECEIVE_WAIT_S = 0.01
_TIMESYNC_PERIOD_S = 0.5
_BEFORE_FLIGHT = frozenset({State.WAIT_FCU, State.WAIT_FEATURES, State.STREAMING, State.OFFBOARD_PENDING, State.ARM_PENDING})
"""In lockstep, a sample these states have no setpoint for is answered with a no-command message."""


class FcuShell:
    """FCU events in, setpoints and requests out (module docstring)."""

    def __init__(self, config: CompanionConfig, store: FeatureStore, once: OnceLog,
                 publish_features: Callable[[dict], None] = lambda message: None, status: StatusFile | None = None,
                 stop: StopFlag | None = None):
        self.config = config
        self.store = store
        self.once = once
        self.publish_features = publish_features
        self.status = status or StatusFile(None, "ibvs-companion")
        self.step = ControlStep(config)
        self.stop = stop or StopFlag()
        self.attitude_q = None
        self.announced_stamp_us = -1
        self._last_reopen_s = -1e9
        self._last_imu_wall_s: float | None = None
        self._streams_asked_s: float | None = None
        self._timesync_sent_s = -1e9
        self._answered_us: int | None = None
        self._given_up_us = -1
        self._answer = None
        self.repeated_samples = 0
        self.skipped_samples = 0
        self.loop_latency_s: float | None = None
        self.flight_stack = ""
        self.setpoints_sent = 0

    # ---- events ---------------------------------------------------------------------------
    def handle(self, link: FcuLink, event, now_s: float) -> None:
        """React to one event from the flight controller."""
        kind = type(event)
        if kind is ImuSample:  # the two of every exchange first
            self.step.on_fcu_input(now_s)
            self._last_imu_wall_s = now_s
            self._control(link, event)
            return
        if kind is Attitude:
            self.step.on_fcu_input(now_s)
            self.attitude_q = event.quat_enu_flu
            return
        if not isinstance(event, BadInput):
            self.step.on_fcu_input(now_s)
        if isinstance(event, Heartbeat):
            if event.stack != self.flight_stack:
                self.flight_stack = event.stack
                log_event(log, "flight_stack", name=event.stack)
            if self._streams_asked_s is None:
                self._ask_streams(link, now_s, "first heartbeat")
            self.step.on_heartbeat(now_s, event.offboard, event.armed)
        elif isinstance(event, FrameAnnounced):
            self.announced_stamp_us = event.time_us
        elif isinstance(event, CommandAck):
            log_event(log, "ack", what=event.request.value, result=event.result)
            self.step.on_ack(event.request, event.accepted)
        elif isinstance(event, LoopLatency):
            self._on_latency(event.latency_s)
        elif isinstance(event, ClockSample):
            if not self.step.clock.add(event.ts1_ns, event.tc1_ns, event.t4_ns):
                self.once("timesync_outlier", f"TIMESYNC round trip of {(event.t4_ns - event.ts1_ns) / 1e6:.1f} ms left out "
                                              "of the clock estimate (far longer than the usual)")
        elif isinstance(event, BadInput):
            self.once(reason_key(event.reason, "bad_fcu_input_"), event.reason)

    def _control(self, link: FcuLink, imu: ImuSample) -> None:
        c = self.config.clock
        if imu.time_us == self._answered_us and self._answer is not None:
            link.send_setpoint(imu.time_us, self._answer)  # the same sample again: the same answer
            self.repeated_samples += 1
            return
        rate = c.control_rate_hz
        if (not c.lockstep and self._answered_us is not None
                and 0 <= imu.time_us - self._answered_us < 0.9e6 / rate):  # faster than the control rate
            self.skipped_samples += 1
            return
        if imu.time_us < self.announced_stamp_us - 1_000_000:
            self.announced_stamp_us = -1  # the FC restarted: its old announcements mean nothing
        if c.lockstep and 0 <= self.announced_stamp_us <= imu.time_us and self.announced_stamp_us != self._given_up_us:
            if not self.store.wait_processed(self.announced_stamp_us * 1000, c.frame_wait_s):
                # lost on the way (or very late): wait for it once, not at every step until the next frame
                self._given_up_us = self.announced_stamp_us
                self.once("frame_wait_timeout", f"frame of t={self.announced_stamp_us} us not processed within "
                                                f"{c.frame_wait_s:g} s: going on without it")
        result = self.step.step(imu, self.attitude_q, *self.store.snapshot())
        self._act(link, result, imu.time_us)

    def _act(self, link: FcuLink, result: StepResult, time_us: int) -> None:
        for request in result.requests:
            self._request(link, request)
        self._report_transitions(link, result.transitions)
        if result.problem is not None:
            self.once(*result.problem)
        f = result.new_features
        if f is not None:
            if log.isEnabledFor(logging.DEBUG):
                log_event(log, "features", logging.DEBUG, stamp_ns=f.stamp_ns, s=",".join(f"{v:.5f}" for v in f.s))
            self.publish_features({"stamp_ns": f.stamp_ns, "s": f.s.tolist(), "points": f.points.tolist()})
        self._answered_us, self._answer = time_us, result.command
        if result.command is not None:
            link.send_setpoint(time_us, result.command)
            self.setpoints_sent += 1
        elif self.config.clock.lockstep and self.step.state in _BEFORE_FLIGHT:
            link.send_no_setpoint(time_us)  # seen, nothing to command: the lockstep clock goes on

    def _request(self, link: FcuLink, request: Request, **why) -> None:
        link.send_request(request)
        log_event(log, "request", what=request.value, **why)

    def _on_latency(self, latency_s: float) -> None:
        self.loop_latency_s = latency_s
        if self.step.on_loop_latency(latency_s):
            slow = self.step.slow_link
            log_event(log, "loop_latency", logging.WARNING if slow else logging.INFO, latency_s=round(latency_s, 4),
                      bound_s=self.config.failsafe.max_loop_latency_s, action="hold, then LAND if it lasts" if slow else "resume")

    def _ask_streams(self, link: FcuLink, now_s: float, why: str) -> None:
        """SET_MESSAGE_INTERVAL for the streams the control step runs on (where the stack needs it)."""
        self._streams_asked_s = now_s
        self._request(link, Request.STREAMS, why=why)

    def _report_transitions(self, link: FcuLink, transitions) -> None:
        for old, new, why in transitions:
            log_event(log, "state", **{"from": old, "to": new, "why": why})
            link.send_status(f"ibvs: {new}: {why}")

    # ---- periodic duties ---------------------------------------------------------------------
    def tick(self, link: FcuLink, now_s: float) -> None:
        """Duties between events: the FCU timeout, TIMESYNC, asking for silent streams, and, once
        the FCU has been silent for ``fcu_timeout_s``, reopening the link then and every
        ``fcu_timeout_s`` after (a restarted FCU may sit behind a new address: a host name is
        resolved again)."""
        step, timeout = self.step, self.config.failsafe.fcu_timeout_s
        transitions = step.check_fcu(now_s)
        if step.fc_time_s is not None and now_s - self._timesync_sent_s >= _TIMESYNC_PERIOD_S:
            self._timesync_sent_s = now_s
            link.send_timesync(int(round(step.fc_time_s * 1e9)))
        self._report_transitions(link, transitions)
        heard_s = step.last_heartbeat_wall_s
        heard = heard_s is not None and now_s - heard_s < timeout
        imu_silent = self._last_imu_wall_s is None or now_s - self._last_imu_wall_s > _IMU_SILENT_S
        if heard and imu_silent and self._streams_asked_s is not None and now_s - self._streams_asked_s >= _IMU_SILENT_S:
            self._ask_streams(link, now_s, "FCU heard, IMU stream silent (a restarted FCU forgets its streams)")
        if step.state is State.WAIT_FCU and heard_s is not None and now_s - max(heard_s, self._last_reopen_s) > timeout:
            self._last_reopen_s = now_s
            try:
                link.reopen()
                log_event(log, "link_reopened", reason="FCU silent")
            except OSError as exc:
                self.once("link_reopen_failed", f"could not reopen the FCU link: {exc}")

    def shutdown(self, link: FcuLink) -> None:
        """Stop: ask for LAND if flying, stop streaming."""
        requests, transitions = self.step.stop()
        for request in requests:
            self._request(link, request)
        self._report_transitions(link, transitions)

    # ---- the daemon's loop ---------------------------------------------------------------------
    def serve(self, link: FcuLink, report: Callable[[], None]) -> None:
        """The wall-clock loop on an open link until the stop flag is set; always ends with
        :meth:`shutdown` and a last ``report()``."""
        next_heartbeat = next_report = 0.0
        try:
            while not self.stop.requested:
                now = time.monotonic()
                if now >= next_heartbeat:
                    link.send_heartbeat()
                    next_heartbeat = now + _HEARTBEAT_PERIOD_S
                if now >= next_report:
                    if next_report:
                        report()
                    next_report = now + _REPORT_PERIOD_S
                self.tick(link, now)
                if self.status.due():
                    self.status.update(state=self.step.state.value, setpoints_sent=self.setpoints_sent,
                                       frame_age_ms=self._frame_age_ms(), **self._clock_fields())
                for event in link.receive(_RECEIVE_WAIT_S):
                    try:
                        self.handle(link, event, time.monotonic())
                    except Exception as exc:  # one bad event must not stop the daemon
                        self.once(f"unhandled_{type(event).__name__}", f"{type(exc).__name__}: {exc}")
        finally:
            self.shutdown(link)
            report()

    def _frame_age_ms(self) -> float | str:
        """The newest usable frame's age (ms, FC clock) as the state machine sees it, or "none"."""
        age = self.step.feature_age_s
        return "none" if age is None else round(age * 1e3, 1)

    def _clock_fields(self) -> dict:
        """The FC's clock as TIMESYNC measures it (after the first answer): FC minus our
        ``CLOCK_MONOTONIC`` (s), its drift against ours (ppm) and the median round trip (ms)."""
        clock = self.step.clock
        if not clock.ready:
            return {}
        return dict(fc_clock_offset_s=round(clock.offset_ns * 1e-9, 6), fc_clock_drift_ppm=round(clock.drift_ppm, 2),
                    timesync_round_trip_ms=round(clock.round_trip_ns * 1e-6, 3))

    def report_fields(self) -> dict:
        """The counters of the status log line."""
        thrust, torque = self.step.saturations
        return dict(state=self.step.state.value, setpoints_sent=self.setpoints_sent, frames_used=self.store.used,
                    **dict(self.step.counts), **{f"bad_{k}": v for k, v in self.once.counts.items()},
                    thrust_saturations=thrust, torque_saturations=torque,
                    loop_latency_s="unknown" if self.loop_latency_s is None else round(self.loop_latency_s, 4),
                    frame_age_ms=self._frame_age_ms(), **self._clock_fields(),
                    repeated_imu_samples=self.repeated_samples, skipped_imu_samples=self.skipped_samples)
