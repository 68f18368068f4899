"""The start-up and failsafe state machine driven through random event sequences (hypothesis), and
the rules that keep the companion from taking a vehicle back."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.supervisor import FailsafeConfig, Output, Request, StartupConfig, State, Supervisor


def _supervisor():
    return Supervisor(StartupConfig(stream_before_offboard_s=1.0, arm=True, retry_s=0.5), FailsafeConfig())


def _fly(sup: Supervisor) -> None:
    """Up to ACTIVE: heartbeat, features, stream, OFFBOARD confirmed by the heartbeat, armed."""
    sup.on_fcu_heartbeat(0.0)
    sup.tick(0.0, 0.0, False)
    sup.tick(1.1, 0.0, False)
    sup.on_ack(Request.OFFBOARD, True)
    sup.on_fcu_heartbeat(1.2, offboard=True, armed=False)
    sup.on_ack(Request.ARM, True)
    sup.on_fcu_heartbeat(1.3, offboard=True, armed=True)
    assert sup.state == State.ACTIVE


def test_the_fcu_leaving_offboard_ends_the_flight_for_the_companion():
    sup = _supervisor()
    _fly(sup)
    sup.on_fcu_heartbeat(2.0, offboard=False, armed=True)  # one heartbeat may predate the change
    assert sup.state == State.ACTIVE
    sup.on_fcu_heartbeat(3.0, offboard=False, armed=True)  # a pilot or the FC's failsafe has it
    assert sup.state == State.DONE
    d = sup.tick(3.1, 0.0, False)
    assert d.output is Output.NONE and d.requests == ()


def test_a_disarm_reported_by_the_heartbeat_ends_the_flight():
    sup = _supervisor()
    _fly(sup)
    sup.on_fcu_heartbeat(2.0, offboard=True, armed=False)
    sup.on_fcu_heartbeat(3.0, offboard=True, armed=True)  # not two in a row
    assert sup.state == State.ACTIVE
    sup.on_fcu_heartbeat(4.0, offboard=True, armed=False)
    sup.on_fcu_heartbeat(5.0, offboard=True, armed=False)
    assert sup.state == State.DONE


def test_the_fcu_back_after_a_silence_in_flight_is_not_taken_back_unless_it_restarted():
    sup = _supervisor()
    _fly(sup)
    sup.check_fcu(1.3 + 3.1)
    assert sup.state == State.WAIT_FCU
    sup.on_fcu_heartbeat(5.0, offboard=False, armed=True)  # back, landing on its failsafe
    assert sup.state == State.DONE and sup.tick(5.0, 0.0, False).requests == ()
    sup.on_fcu_restart()  # its clock started again: a new flight
    assert sup.state == State.WAIT_FEATURES


def test_landing_survives_a_heartbeat_loss():
    sup = _supervisor()
    _fly(sup)
    assert sup.tick(4.0, 2.5, False).requests == (Request.LAND,)
    sup.check_fcu(100.0)
    assert sup.state == State.LANDING


events = st.one_of(
    st.tuples(st.just("heartbeat"), st.sampled_from([True, False, None]), st.sampled_from([True, False, None])),
    st.tuples(st.just("ack"), st.sampled_from([Request.OFFBOARD, Request.ARM, Request.LAND, Request.HEARTBEAT]), st.booleans()),
    st.tuples(st.just("tick"), st.sampled_from([None, 0.0, 0.1, 0.5, 3.0]), st.booleans()),
    st.tuples(st.just("silence"), st.floats(0.0, 5.0), st.none()),
    st.tuples(st.just("restart"), st.none(), st.none()),
    st.tuples(st.just("stop"), st.none(), st.none()),
    st.tuples(st.just("latency"), st.sampled_from([0.001, 0.03, 0.05, 0.2]), st.none()),
)


@pytest.mark.property
@settings(max_examples=2000, deadline=None)
@given(st.lists(events, max_size=60))
def test_no_arm_after_a_failsafe_without_a_restart_and_nothing_after_done(sequence):
    sup = _supervisor()
    wall = fc = 0.0
    ended = False  # LANDING or DONE seen since the last FCU restart
    for kind, a, b in sequence:
        requests: tuple[Request, ...] = ()
        if kind == "heartbeat":
            sup.on_fcu_heartbeat(wall, a, b)
        elif kind == "ack":
            sup.on_ack(a, b)
        elif kind == "tick":
            fc += 0.6
            decision = sup.tick(fc, a, b)
            requests = decision.requests
            if sup.state in (State.DONE, State.STOPPED, State.WAIT_FCU, State.WAIT_FEATURES):
                assert decision.output is Output.NONE
            if sup.state == State.DONE:
                assert requests == ()
            if sup.slow_link:  # a late setpoint is never a control one: hold level, or nothing
                assert decision.output in (Output.HOLD, Output.NONE)
            if a is not None and a > 2.0 and sup.state == State.LANDING and decision.requests:
                assert decision.requests == (Request.LAND,)
        elif kind == "silence":
            wall += a
            sup.check_fcu(wall)
        elif kind == "latency":
            sup.on_loop_latency(a, fc)
        elif kind == "restart":
            sup.on_fcu_restart()
            ended = False
        else:
            requests = sup.stop()
            assert sup.state == State.STOPPED
        if sup.state in (State.LANDING, State.DONE):
            ended = True
        if ended:
            assert Request.ARM not in requests and Request.OFFBOARD not in requests, (sup.state, sequence)
        wall += 0.2


def test_a_slow_loop_holds_level_and_lands_after_stale_land_s_of_it_and_a_fast_one_resumes():
    sup = _supervisor()
    _fly(sup)
    sup.on_loop_latency(0.06, 2.0)
    assert sup.tick(2.0, 0.0, False).output is Output.HOLD
    sup.on_loop_latency(0.005, 2.5)  # back under the bound: control again
    assert sup.tick(2.5, 0.0, False).output is Output.CONTROL
    sup.on_loop_latency(0.06, 3.0)
    assert sup.tick(4.9, 0.0, False).output is Output.HOLD
    d = sup.tick(5.0, 0.0, False)
    assert sup.state == State.LANDING and d.requests == (Request.LAND,)


def test_a_link_slow_from_the_start_never_starts_a_flight():
    sup = _supervisor()
    sup.on_fcu_heartbeat(0.0)
    sup.on_loop_latency(0.06, 0.0)
    for k in range(50):
        assert sup.tick(k * 0.1, 0.0, False).output is Output.NONE
    assert sup.state == State.WAIT_FEATURES
