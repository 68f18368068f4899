"""The companion's start-up and failsafe state machine. Pure: times are passed in.

``fc_time_s`` is the flight controller's clock (the IMU stamps: sim time in
SITL), so start-up and feature-age rules are deterministic in lockstep.
Whether the FCU is alive is timed in both clocks, each by what it can tell: its
heartbeats by its own clock (a heartbeat's FC time is the newest IMU stamp when
it arrived; a SITL running at a third of real time still heartbeats once per
sim second), and its link by ``wall_s`` (monotonic): no message at all for
``fcu_timeout_s`` of wall time is a dead link whatever its clock says.

    WAIT_FCU -> WAIT_FEATURES -> STREAMING -(stream_before_offboard_s)-> OFFBOARD_PENDING
      -(a heartbeat in the offboard mode)-> ARM_PENDING -(a heartbeat armed)-> ACTIVE
      -(features older than stale_land_s, or the loop latency too high for as long)-> LANDING
    any -(no FCU heartbeat for fcu_timeout_s)-> WAIT_FCU;  stop() -> STOPPED
    ACTIVE -(a heartbeat out of the offboard mode, or disarmed)-> DONE
    WAIT_FCU -(the FCU back after a flight, its clock not reset; or first heard armed, unless takeover)-> DONE
    DONE, LANDING -(the FCU restarted: its clock went back)-> WAIT_FEATURES

The companion never takes a vehicle back: once the flight controller has left the offboard mode
(a pilot, or its own failsafe landing), disarmed, or come back from a silence after a flight, the
companion sends nothing more (DONE) until the flight controller restarts (its clock starts again)
or the daemon does. Nor does a restarted daemon: a vehicle already armed when the daemon first
hears its FCU is someone else's flight (a pilot's, a failsafe's, or the one a crashed daemon left),
and the daemon stays in DONE unless ``[startup] takeover`` is set, so a crash loop under systemd or
Docker never retakes it. LANDING and DONE survive a heartbeat loss.

The offboard mode and the armed state count as granted only when a heartbeat shows
them: an accepted ACK alone is not enough (PX4 acknowledges OFFBOARD it then does
not enter when no setpoints stream); after an accepted ACK the supervisor asks for
a heartbeat (``heartbeat`` request), and a heartbeat in another mode, or disarmed,
after that sends the request again.

Output while streaming: ``control`` with fresh features; ``hold`` (level, the
weight carried and the vertical speed braked: eq. 56 with ``s = s*`` plus
:func:`companion.vertical_speed.hold_thrust_n`) when the last frame was rejected, the
features are older than ``stale_hold_s``, or the newest loop-latency measurement
is above ``max_loop_latency_s`` (a setpoint that arrives that late steers a vehicle
that has moved on); ``none`` when not streaming.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

__all__ = ["StartupConfig", "FailsafeConfig", "State", "Output", "Request", "Decision", "Supervisor"]


@dataclass(frozen=True)
class StartupConfig:
    """Stream this long (s) before asking for OFFBOARD; arm after it is granted if ``arm``.
    ``takeover``: a vehicle already armed when the daemon first hears its FCU (a pilot's, a
    failsafe's, or a crashed companion's flight) is left alone unless this is set."""

    stream_before_offboard_s: float = 1.2
    arm: bool = True
    retry_s: float = 0.5
    takeover: bool = False


@dataclass(frozen=True)
class FailsafeConfig:
    """Feature age (s) for hold-level and for stop + LAND; FCU timeout (s: heartbeats in the FC's
    clock, the link in wall time); the loop latency (s, FC clock: an IMU sample's trip to us plus
    ours back, measured with TIMESYNC) above which we hold, and after ``stale_land_s`` of it land;
    the hold's vertical damping (1/s: braking m/s^2 per m/s of vertical speed, 0: none)."""

    stale_hold_s: float = 0.2
    stale_land_s: float = 2.0
    fcu_timeout_s: float = 3.0
    max_loop_latency_s: float = 0.04
    hold_vertical_damping_1_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0 < self.stale_hold_s < self.stale_land_s or not self.fcu_timeout_s > 0:
            raise ValueError("need 0 < stale_hold_s < stale_land_s and fcu_timeout_s > 0")
        if not self.max_loop_latency_s >= 0:
            raise ValueError("max_loop_latency_s must be >= 0 (0: no latency failsafe)")
        if not 0 <= self.hold_vertical_damping_1_s <= 20:
            raise ValueError("hold_vertical_damping_1_s must be in 0-20 1/s (0: the hold does not brake)")


class State(Enum):
    WAIT_FCU = "WAIT_FCU"
    WAIT_FEATURES = "WAIT_FEATURES"
    STREAMING = "STREAMING"
    OFFBOARD_PENDING = "OFFBOARD_PENDING"
    ARM_PENDING = "ARM_PENDING"
    ACTIVE = "ACTIVE"
    LANDING = "LANDING"
    DONE = "DONE"
    STOPPED = "STOPPED"


class Output(Enum):
    """What a step sends: nothing, eq. 56 on fresh features, or the level hold."""

    NONE = "none"
    CONTROL = "control"
    HOLD = "hold"


class Request(Enum):
    """What the companion asks of the flight controller: its offboard mode, arming, LAND, a
    heartbeat (to confirm a mode or the armed state), the telemetry streams it runs on."""

    OFFBOARD = "offboard"
    ARM = "arm"
    LAND = "land"
    HEARTBEAT = "heartbeat"
    STREAMS = "streams"


_STREAMING_STATES = {State.STREAMING, State.OFFBOARD_PENDING, State.ARM_PENDING, State.ACTIVE}
_STICKY_STATES = {State.LANDING, State.DONE, State.STOPPED}
_DISAGREEING_HEARTBEATS = 2
"""Heartbeats in a row out of offboard (or disarmed) that end the flight: one may still show the
state from before the ACK the companion acted on."""


@dataclass(frozen=True)
class Decision:
    """What to send this step, and what to ask the flight controller."""

    output: Output
    requests: tuple[Request, ...] = ()


@dataclass
class Supervisor:
    startup: StartupConfig
    failsafe: FailsafeConfig
    state: State = State.WAIT_FCU
    transitions: list[tuple[str, str, str]] = field(default_factory=list)
    _last_heartbeat_wall: float | None = None
    _last_heartbeat_fc: float | None = None
    _last_input_wall: float | None = None
    _stream_start: float = 0.0
    _last_request: float = -1e9
    _pending: tuple[Request, ...] = ()
    _flew: bool = False
    _heard: bool = False
    _disagreeing: int = 0
    _slow_since: float | None = None

    def _go(self, state: State, why: str) -> None:
        if state != self.state:
            self.transitions.append((self.state.value, state.value, why))
            self.state = state
            if state == State.ACTIVE:
                self._flew, self._disagreeing = True, 0
            if state in (State.DONE, State.STOPPED):
                self._pending = ()

    def drain_transitions(self) -> list[tuple[str, str, str]]:
        out, self.transitions = self.transitions, []
        return out

    # ---- inputs ---------------------------------------------------------------------
    def on_fcu_heartbeat(self, wall_s: float, offboard: bool | None = None, armed: bool | None = None,
                         fc_time_s: float | None = None) -> None:
        """A heartbeat at ``wall_s`` and ``fc_time_s`` (FC clock, None if no IMU stamp yet);
        ``offboard``: whether it shows the offboard mode, ``armed`` its armed flag (None: unknown)."""
        self._last_heartbeat_wall = wall_s
        self._last_heartbeat_fc = fc_time_s
        self.on_fcu_input(wall_s)
        if self.state == State.WAIT_FCU:
            first = not self._heard
            self._heard = True
            if self._flew:
                self._go(State.DONE, "FCU back after a flight it may have ended without us: not taking it back "
                                     "(restart the FCU or the daemon to fly again)")
            elif first and armed and not self.startup.takeover:
                mode = "in the offboard mode" if offboard else "in a pilot's or a failsafe's mode"
                self._go(State.DONE, f"the vehicle was already armed {mode} when we started: not taking it "
                                     "([startup] takeover = false); disarm it or restart the FCU to fly")
            else:
                self._go(State.WAIT_FEATURES, "FCU heartbeat")
        if self.state == State.ACTIVE:
            self._disagreeing = self._disagreeing + 1 if offboard is False or armed is False else 0
            if self._disagreeing >= _DISAGREEING_HEARTBEATS:
                self._go(State.DONE, "the FCU left the offboard mode: a pilot or its failsafe has the vehicle"
                         if offboard is False else "the FCU disarmed")
        if self.state == State.OFFBOARD_PENDING and offboard:
            if self.startup.arm:
                self._go(State.ARM_PENDING, "offboard mode confirmed by the heartbeat")
                self._pending, self._last_request = (Request.ARM,), -1e9
            else:
                self._go(State.ACTIVE, "offboard mode confirmed by the heartbeat (arming left to the pilot)")
        elif self.state == State.OFFBOARD_PENDING and offboard is False and self._pending == (Request.HEARTBEAT,):
            self._pending = (Request.OFFBOARD,)  # acknowledged, yet not in the mode: ask again
        if self.state == State.ARM_PENDING and armed:
            self._go(State.ACTIVE, "armed, confirmed by the heartbeat")
            self._pending = ()
        elif self.state == State.ARM_PENDING and armed is False and self._pending == (Request.HEARTBEAT,):
            self._pending = (Request.ARM,)  # acknowledged, yet not armed: ask again

    @property
    def last_heartbeat_wall_s(self) -> float | None:
        """When the FCU was last heard (wall s, monotonic), None if never."""
        return self._last_heartbeat_wall

    def on_fcu_input(self, wall_s: float) -> None:
        """Any message from the FCU arrived at ``wall_s``."""
        self._last_input_wall = wall_s

    def check_fcu(self, wall_s: float, fc_time_s: float | None = None) -> None:
        """The FCU is lost when its link is silent for ``fcu_timeout_s`` (wall), or its heartbeats
        are older than that in its own clock (``fc_time_s``; wall time while it has none)."""
        if self.state in (State.WAIT_FCU, *_STICKY_STATES) or self._last_heartbeat_wall is None:
            return
        timeout = self.failsafe.fcu_timeout_s
        if self._last_heartbeat_fc is None and fc_time_s is not None:
            self._last_heartbeat_fc = fc_time_s  # heard before its clock was known: as of the first stamp after it
        if wall_s - self._last_input_wall > timeout:
            self._go(State.WAIT_FCU, f"FCU link silent for {timeout:g} s: stop streaming")
        elif self._last_heartbeat_fc is not None and fc_time_s is not None:
            if fc_time_s - self._last_heartbeat_fc > timeout:
                self._go(State.WAIT_FCU, f"no FCU heartbeat for {timeout:g} s of its clock: stop streaming")
        elif wall_s - self._last_heartbeat_wall > timeout:
            self._go(State.WAIT_FCU, f"FCU heartbeat lost for {timeout:g} s: stop streaming")

    def on_fcu_restart(self) -> None:
        """The FCU's clock went back: it rebooted, so the start-up sequence begins again (a new flight)."""
        self._flew = False
        self._last_heartbeat_fc = None
        if self.state not in (State.WAIT_FCU, State.STOPPED):
            self._go(State.WAIT_FEATURES, "FCU restarted")
        self._pending = ()

    def on_loop_latency(self, latency_s: float, fc_time_s: float) -> None:
        """A loop-latency measurement (s, FC clock) made at ``fc_time_s``."""
        bound = self.failsafe.max_loop_latency_s
        if bound > 0 and latency_s > bound:
            self._slow_since = fc_time_s if self._slow_since is None else self._slow_since
        else:
            self._slow_since = None

    @property
    def slow_link(self) -> bool:
        """The newest loop-latency measurement is above the bound."""
        return self._slow_since is not None

    @property
    def done(self) -> bool:
        """The flight ended without the companion (DONE): it sends nothing until the FCU restarts."""
        return self.state == State.DONE

    def on_ack(self, request: Request, accepted: bool) -> None:
        if request is Request.OFFBOARD and self.state == State.OFFBOARD_PENDING and accepted:
            self._pending, self._last_request = (Request.HEARTBEAT,), -1e9  # the heartbeat confirms the mode
        elif request is Request.ARM and self.state == State.ARM_PENDING and accepted:
            self._pending, self._last_request = (Request.HEARTBEAT,), -1e9  # the heartbeat confirms it
        elif request is Request.LAND and accepted:
            self._pending = ()

    def stop(self) -> tuple[Request, ...]:
        """SIGTERM/SIGINT: ask for LAND if we were flying, stop streaming."""
        was_streaming = self.state in _STREAMING_STATES
        self._go(State.STOPPED, "stop requested")
        return (Request.LAND,) if was_streaming else ()

    # ---- the per-IMU-sample step -------------------------------------------------------
    def tick(self, fc_time_s: float, feature_age_s: float | None, frame_rejected: bool) -> Decision:
        """Decide this step's output and requests from the feature age (s, FC clock; None = never)."""
        f, s = self.failsafe, self.startup
        fresh = feature_age_s is not None and feature_age_s <= f.stale_hold_s and not frame_rejected and self._slow_since is None
        if self.state == State.WAIT_FEATURES and fresh:
            self._go(State.STREAMING, "features valid: streaming setpoints")
            self._stream_start = fc_time_s
        if self.state in _STREAMING_STATES and (feature_age_s is None or feature_age_s > f.stale_land_s):
            self._go(State.LANDING, f"features stale for more than {f.stale_land_s:g} s: LAND")
            self._pending, self._last_request = (Request.LAND,), -1e9
        if self.state in _STREAMING_STATES and self._slow_since is not None and fc_time_s - self._slow_since >= f.stale_land_s:
            self._go(State.LANDING, f"loop latency above {f.max_loop_latency_s:g} s for {f.stale_land_s:g} s: LAND")
            self._pending, self._last_request = (Request.LAND,), -1e9
        requests: tuple[Request, ...] = ()
        if self.state == State.STREAMING and fc_time_s - self._stream_start >= s.stream_before_offboard_s:
            self._go(State.OFFBOARD_PENDING, f"streamed {s.stream_before_offboard_s:g} s: requesting OFFBOARD")
            self._pending, self._last_request = (Request.OFFBOARD,), -1e9
        if self.state in (State.OFFBOARD_PENDING, State.ARM_PENDING, State.LANDING) and self._pending:
            if fc_time_s - self._last_request >= s.retry_s:
                requests = self._pending
                self._last_request = fc_time_s
        if self.state not in _STREAMING_STATES:
            return Decision(Output.NONE, requests)
        return Decision(Output.CONTROL if fresh else Output.HOLD, requests)
