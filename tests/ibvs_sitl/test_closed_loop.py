"""In-process closed loop on the paper's Case 1, and the stability condition k > m g a_n."""

import dataclasses

import numpy as np
import pytest

from ibvs_sitl.case import Pose
from companion.supervisor import State
from ibvs_sitl.closed_loop import InProcessRun, simulate

pytestmark = pytest.mark.simulation  # whole in-process runs, seconds each


def _with_spring(case, k, duration_s=None):
    info = case.info if duration_s is None else dataclasses.replace(case.info, duration_s=duration_s)
    return dataclasses.replace(case, controller=dataclasses.replace(case.controller, k_spring=(k, k, k)), info=info)


@pytest.fixture(scope="module")
def case1_run(case1):
    return simulate(case1)


def test_case1_from_point_b_reaches_5cm_and_yaw_by_20s(case1_run):
    run = case1_run
    after = run.time_s >= 20.0
    assert not run.diverged and run.frames_dropped == 0
    assert run.position_error_m[after].max() <= 0.05
    assert np.abs(run.yaw_error_rad[after]).max() <= 0.02


def test_case1_features_converge_to_the_taught_view(case1_run):
    last = case1_run.time_s >= case1_run.time_s[-1] - 5.0
    assert np.abs(case1_run.feature_error[last]).max() < 0.05


def test_hover_at_the_goal_stays_put(case1):
    case = dataclasses.replace(case1, start=case1.goal, info=dataclasses.replace(case1.info, duration_s=10.0))
    run = simulate(case)
    assert run.position_error_m.max() < 1e-3
    assert np.abs(run.yaw_error_rad).max() < 1e-3


def test_printed_spring_k10_tips_over_from_point_b(case1):
    # m g a_n = 0.9 * 9.81 * 5.5 = 48.6 N m > 10: the camera's positive tilt feedback wins.
    run = simulate(_with_spring(case1, 10.0, duration_s=15.0))
    assert run.tilt_rad.max() > 1.2
    assert run.frames_dropped > 0
    assert run.position_error_m[-1] > 1.0


@pytest.mark.parametrize("k", [55.0, 100.0])
def test_spring_above_m_g_a_n_converges_from_point_b(case1, case1_run, k):
    assert k > 0.9 * 9.81 * 5.5
    # K = 100 I is Case 1's own spring: its run is the module's Case 1 run
    run = case1_run if (k, k, k) == case1.controller.k_spring else simulate(_with_spring(case1, k))
    assert not run.diverged
    assert run.position_error_m[-1] <= 0.05
    assert run.tilt_rad.max() < 0.8


def test_printed_spring_k10_oscillates_even_near_point_a(case1):
    # k = 10 > m g a_n = 4.4 at 0.5 m, yet with the 33 ms image period and d1 = 10 kg/m the lateral
    # loop (about 0.6 Hz) grows instead of settling: no convergence even from 7 cm.
    case = dataclasses.replace(_with_spring(case1, 10.0, duration_s=30.0), start=Pose((0.05, 0.05, 0.5), 0.1))
    run = simulate(case)
    late = run.time_s >= 20.0
    assert run.position_error_m[late].min() < 0.3
    assert np.ptp(run.position_m[late, 0]) > 0.15


@pytest.mark.parametrize("damping_1_s, hits_hard", [(0.0, True), (2.0, False)])
def test_a_long_camera_stall_in_a_fast_descent_is_braked_by_the_hold_not_flown_into_the_ground(damping_1_s, hits_hard):
    """The review's "long-stall hold that hit the ground": the level mode descends at ~2 m/s 1 s after
    the release; a hold that only carries the weight keeps that speed and touched down at 1.8 m/s in
    OFFBOARD before its 2 s were up. With the vertical speed braked it lands by the FC's AUTO_LAND."""
    from ibvs_sitl.case import load_case
    from ibvs_sitl.run_configs import companion_config_for
    from ibvs_sitl.shipped import configs_dir

    case = load_case(configs_dir() / "cases" / "case1-level.toml")
    case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=8.0))
    config = companion_config_for(case)
    config = dataclasses.replace(config, failsafe=dataclasses.replace(config.failsafe, hold_vertical_damping_1_s=damping_1_s))
    run = simulate(case, camera_stall=(1.0, 15.0), companion=config)
    touchdown = next(e for e in run.events if e.startswith("touchdown"))
    speed = float(touchdown.split()[2])
    landing_first = run.events.index("mode OFFBOARD -> AUTO_LAND") < run.events.index(touchdown)
    if hits_hard:
        assert speed > 1.5 and not landing_first, run.events
    else:
        assert speed <= 0.6 and landing_first, run.events


def test_body_rates_held_for_4_ms_fly_case1_as_1_khz_does_without_a_torque_oscillation(case1, case1_run):
    """The default 250 Hz body rates (``case1_run``) against the paper's 1 kHz. The plant's rate
    loop flies the damping on its own gyro (its gain is eq. 56's gamma): with a weaker one (0.6)
    the law's ``-gamma omega`` on a 4 ms old ``omega`` made a 125 Hz torque oscillation at hover,
    0.61 N m from one 10 ms record to the next."""
    from ibvs_sitl.case import with_control_rate
    from ibvs_sitl.metrics import convergence_time

    fast = simulate(with_control_rate(case1, 1000))
    assert abs(convergence_time(case1_run) - convergence_time(fast)) < 0.05  # 14.39 s both (measured)
    for run in (case1_run, fast):
        last = run.time_s >= run.time_s[-1] - 10.0
        assert np.abs(np.diff(run.torque_nm[last], axis=0)).mean() < 0.005  # measured 1e-4, 2e-4 N m


def test_the_far_start_on_saturating_rotors_converges_with_body_rates_at_250_hz():
    """The paper's mode from 20 m up and 5 m off on 0-6 N rotors (saturated on ~20 % of the steps):
    converged at 28.5 s (28.2 s at 1 kHz); with the old rate-loop gain it stalled 1.3 m above the goal."""
    from ibvs_sitl.case import load_case
    from ibvs_sitl.metrics import convergence_time
    from tests.conftest import CASES

    run = simulate(load_case(CASES / "case-far.toml"))
    assert convergence_time(run) is not None and run.position_error_m[-1] < 0.05


def _released(run, timeout_s=10.0):
    while run.plant.release_time_us is None:
        assert run.plant.time_s < timeout_s, run.shell.step.state
        run.advance()


def test_in_process_the_daemons_shell_answers_a_repeated_imu_sample_with_the_same_setpoint(case1):
    # a lockstep-only behaviour of the daemon (the plant resends a sample it got no answer to),
    # happening in process because the in-process loop runs the daemon's own FCU shell
    run = InProcessRun(case1)
    _released(run)
    for _ in range(40):
        run.advance()
    applied = []
    original = run.plant.fc.on_setpoint
    run.plant.fc.on_setpoint = lambda sp, now_s: applied.append(sp) or original(sp, now_s)
    run.link.resend_imu()
    for event in run.link.receive(0.0):
        run.shell.handle(run.link, event, run.plant.time_s)
    run.link.resend_imu()
    run.advance()  # the resent sample first, then this step's own telemetry
    assert run.shell.repeated_samples == 2 and len(applied) >= 2
    assert np.array_equal(applied[0].rates_flu_rad_s, applied[1].rates_flu_rad_s)
    assert applied[0].thrust_norm == applied[1].thrust_norm


def test_in_process_start_up_asks_the_streams_then_offboard_and_arming_confirmed_by_heartbeats(case1):
    run = InProcessRun(case1)
    _released(run)  # armed in OFFBOARD: the plant lets go; the companion waits for a heartbeat to say so
    assert run.shell.step.state is State.ARM_PENDING and run.plant.fc.armed
    for _ in range(20):
        run.advance()
    assert run.shell.step.state is State.ACTIVE
    assert run.shell.flight_stack == "px4"
    assert run.link.streams.every["HIGHRES_IMU"] == 4  # the streams request asked for the 250 Hz control rate
