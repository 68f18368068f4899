"""Quadrotor rigid body, rotor mixer and IMU against analytic motion."""

import math

import numpy as np
import pytest

from ibvs_common.frames import quat_from_euler, quat_to_matrix, tilt_of
from sitl_plant.imu import Imu, ImuNoise
from sitl_plant.mixer import Mixer, RotorLimits
from sitl_plant.rigid_body import RigidBodyParams, RigidBodyState, energy, specific_force, step

PAPER = RigidBodyParams()  # m = 0.9, I = diag(1.2, 1.2, 2.0)e-3, d1 = 10, d2 = 0.5
DT = 1e-3


def _run(state, params, thrust, torque, seconds, dt=DT):
    for _ in range(int(round(seconds / dt))):
        state = step(state, params, thrust, np.asarray(torque, dtype=float), dt)
    return state


def test_hover_holds_for_ten_seconds():
    start = RigidBodyState.at_rest((0.0, 0.0, 0.5), quat_from_euler(0, 0, 0.7))
    end = _run(start, PAPER, PAPER.mass_kg * PAPER.gravity_m_s2, np.zeros(3), 10.0)
    assert np.linalg.norm(end.position_m - start.position_m) < 1e-3
    assert np.linalg.norm(end.omega_rad_s) < 1e-12


def test_free_fall_without_drag_is_exact():
    params = RigidBodyParams(d1_kg_m=0.0)
    end = _run(RigidBodyState.at_rest((0.0, 0.0, 100.0)), params, 0.0, np.zeros(3), 2.0)
    assert end.position_m[2] == pytest.approx(100.0 - 0.5 * 9.81 * 4.0, abs=1e-9)
    assert end.velocity_m_s[2] == pytest.approx(-9.81 * 2.0, abs=1e-9)


def test_free_fall_with_drag_reaches_terminal_speed():
    end = _run(RigidBodyState.at_rest((0.0, 0.0, 100.0)), PAPER, 0.0, np.zeros(3), 5.0)
    assert -end.velocity_m_s[2] == pytest.approx(math.sqrt(0.9 * 9.81 / 10.0), rel=1e-3)


def test_small_torque_step_matches_analytic_response():
    params = RigidBodyParams(d2_kg_m2=0.0)
    torque = 1e-4  # N m about x
    t = 0.2
    end = _run(RigidBodyState.at_rest((0, 0, 1.0)), params, 0.0, (torque, 0.0, 0.0), t)
    inertia = params.inertia_kg_m2[0]
    assert end.omega_rad_s[0] == pytest.approx(torque / inertia * t, rel=1e-9)
    assert tilt_of(end.quat) == pytest.approx(0.5 * torque / inertia * t * t, rel=1e-9)


def test_rate_under_quadratic_drag_settles_at_analytic_speed():
    torque = 0.02  # N m about z: d2 w^2 = torque
    end = _run(RigidBodyState.at_rest((0, 0, 1.0)), PAPER, 0.0, (0.0, 0.0, torque), 0.5)
    assert end.omega_rad_s[2] == pytest.approx(math.sqrt(torque / PAPER.d2_kg_m2), rel=1e-6)


def test_stiff_rotational_drag_does_not_diverge_at_1ms():
    state = RigidBodyState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.array([80.0, -60.0, 40.0]))
    previous = np.abs(state.omega_rad_s)
    for _ in range(200):
        state = step(state, PAPER, 0.0, np.zeros(3), DT)
        now = np.abs(state.omega_rad_s)
        assert np.all(now <= previous + 1e-12)
        previous = now
    assert np.all(np.isfinite(state.omega_rad_s)) and np.abs(state.omega_rad_s).max() < 1.0
    # the explicit Euler step of the same drag blows up: w' = w - dt d2/I |w| w
    w = 80.0
    w = w - DT * PAPER.d2_kg_m2 / 1.2e-3 * abs(w) * w
    assert abs(w) > 80.0


def test_quaternion_stays_unit_under_tumbling():
    rng = np.random.default_rng(0)
    state = RigidBodyState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), rng.normal(0, 5, 3))
    for _ in range(5000):
        state = step(state, PAPER, 9.0, rng.normal(0, 0.01, 3), DT)
        assert abs(np.linalg.norm(state.quat) - 1.0) < 1e-12


def test_energy_only_decreases_under_drag():
    rng = np.random.default_rng(1)
    for _ in range(5):
        state = RigidBodyState(
            np.array([0, 0, 10.0]), rng.normal(0, 3, 3), quat_from_euler(*rng.uniform(-1, 1, 3)), rng.normal(0, 10, 3)
        )
        e_prev = energy(state, PAPER)
        for _ in range(2000):
            state = step(state, PAPER, 0.0, np.zeros(3), DT)
            e_now = energy(state, PAPER)
            assert e_now <= e_prev + 1e-12
            e_prev = e_now


def test_specific_force_reads_gravity_reaction_at_hover_and_zero_in_free_fall():
    q = quat_from_euler(0.1, -0.2, 0.5)
    hover_thrust = PAPER.mass_kg * PAPER.gravity_m_s2
    before = RigidBodyState.at_rest((0, 0, 1.0), q)
    # tilted with thrust along body z: specific force is thrust / m along body z
    after = step(before, RigidBodyParams(d1_kg_m=0.0), hover_thrust, np.zeros(3), DT)
    np.testing.assert_allclose(specific_force(before, after, PAPER, DT), [0, 0, 9.81], atol=1e-9)
    after = step(before, RigidBodyParams(d1_kg_m=0.0), 0.0, np.zeros(3), DT)
    np.testing.assert_allclose(specific_force(before, after, PAPER, DT), 0.0, atol=1e-9)


def test_mixer_round_trip_and_rotor_layout():
    mixer = Mixer(0.3, 0.0158, RotorLimits(-math.inf, math.inf))
    rotors, saturated = mixer.rotor_thrusts(8.0, np.array([0.1, -0.2, 0.01]))
    assert not saturated
    thrust, torque = mixer.wrench(rotors)
    assert thrust == pytest.approx(8.0)
    np.testing.assert_allclose(torque, [0.1, -0.2, 0.01], atol=1e-12)
    # positive pitch torque (about body y, left) comes from the back rotor 3 pushing harder
    rotors, _ = mixer.rotor_thrusts(8.0, np.array([0.0, 0.3, 0.0]))
    assert rotors[2] > rotors[0]
    # torque of each rotor is r x f: rotor 2 sits at +y and rolls about +x
    np.testing.assert_allclose(mixer.wrench(np.array([0.0, 1.0, 0.0, 0.0]))[1], [0.3, 0.0, -0.0158])


def test_mixer_saturates_per_rotor_and_reports_it():
    mixer = Mixer(0.3, 0.0158, RotorLimits(0.0, 4.0))
    thrust, torque, saturated = mixer.realise(8.0, np.array([0.0, 2.0, 0.0]))
    assert saturated
    rotors, _ = mixer.rotor_thrusts(8.0, np.array([0.0, 2.0, 0.0]))
    assert rotors.min() == 0.0 and rotors.max() == 4.0
    assert torque[1] < 2.0
    with pytest.raises(ValueError):
        RotorLimits(5.0, 1.0)


def test_imu_noise_is_seeded_and_unbiased_without_bias():
    noise = ImuNoise(gyro_rad_s=0.01, accel_m_s2=0.1)
    a = [Imu(noise, seed=4).sample(np.zeros(3), np.array([0, 0, 9.81])) for _ in range(2)]
    np.testing.assert_array_equal(a[0].gyro_rad_s, a[1].gyro_rad_s)
    imu = Imu(noise, seed=5)
    samples = np.array([imu.sample(np.zeros(3), np.array([0, 0, 9.81])).accel_m_s2 for _ in range(4000)])
    np.testing.assert_allclose(samples.mean(axis=0), [0, 0, 9.81], atol=0.01)
    assert samples[:, 0].std() == pytest.approx(0.1, rel=0.05)
    biased = Imu(ImuNoise(gyro_bias_rad_s=(0.01, 0.0, -0.02))).sample(np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(biased.gyro_rad_s, [0.01, 0.0, -0.02])


def test_gravity_direction_matches_rotation_matrix():
    from ibvs_common.frames import gravity_direction

    q = quat_from_euler(0.3, -0.4, 1.0)
    np.testing.assert_allclose(gravity_direction(q), quat_to_matrix(q).T @ [0, 0, -1.0], atol=1e-15)


def test_imu_saturates_at_a_mems_full_scale_as_a_touchdown_jolt_would_read():
    from companion.fcu_link import ACCEL_RANGE_M_S2, GYRO_RANGE_RAD_S
    from sitl_plant.imu import ACCEL_FULL_SCALE_M_S2, GYRO_FULL_SCALE_RAD_S, Imu

    jolt = Imu().sample(np.array([50.0, -50.0, 1.0]), np.array([0.0, 0.0, 410.0]))  # 0.41 m/s stopped in 1 ms
    assert jolt.gyro_rad_s == (GYRO_FULL_SCALE_RAD_S, -GYRO_FULL_SCALE_RAD_S, 1.0)
    assert jolt.accel_m_s2[2] == ACCEL_FULL_SCALE_M_S2
    # and full scale is a reading the companion accepts (its range check refuses only the impossible)
    assert GYRO_FULL_SCALE_RAD_S < GYRO_RANGE_RAD_S and ACCEL_FULL_SCALE_M_S2 < ACCEL_RANGE_M_S2


def test_the_plain_float_imu_equals_its_numpy_reference():
    """The IMU's sample is plain-float arithmetic for speed; numpy's add and clip give the same bits."""
    from sitl_plant.imu import ACCEL_FULL_SCALE_M_S2, GYRO_FULL_SCALE_RAD_S

    noise = ImuNoise(gyro_rad_s=0.02, accel_m_s2=0.3, gyro_bias_rad_s=(0.01, -0.02, 0.003))
    imu, rng, draws = Imu(noise, seed=9), np.random.default_rng(9), np.random.default_rng(3)
    for _ in range(500):
        omega, force = draws.normal(0, 20, 3), draws.normal(0, 100, 3)
        got = imu.sample(omega, force)
        gyro = np.clip(omega + np.asarray(noise.gyro_bias_rad_s) + rng.normal(0, 0.02, 3), -GYRO_FULL_SCALE_RAD_S, GYRO_FULL_SCALE_RAD_S)
        accel = np.clip(force + rng.normal(0, 0.3, 3), -ACCEL_FULL_SCALE_M_S2, ACCEL_FULL_SCALE_M_S2)
        np.testing.assert_array_equal(got.gyro_rad_s, gyro)
        np.testing.assert_array_equal(got.accel_m_s2, accel)
    nan = Imu().sample(np.array([np.nan, np.inf, -np.inf]), np.zeros(3)).gyro_rad_s
    assert np.isnan(nan[0]) and nan[1:] == (GYRO_FULL_SCALE_RAD_S, -GYRO_FULL_SCALE_RAD_S)


def _numpy_reference_step(state, params, thrust, torque, dt):
    """The rigid-body step written with numpy 3-vectors and R(q): what the plain-float step computes."""
    R, m, g = quat_to_matrix(state.quat), params.mass_kg, params.gravity_m_s2
    predicted = state.velocity_m_s + dt * (R[:, 2] * thrust / m - np.array([0.0, 0.0, g]))
    beta = dt * params.d1_kg_m / m

    def implicit(c, b):
        return np.sign(c) * (np.sqrt(1 + 4 * b * np.abs(c)) - 1) / (2 * b) if np.all(b > 0) else c

    velocity = R @ implicit(R.T @ predicted, beta)
    position = state.position_m + 0.5 * dt * (state.velocity_m_s + velocity)
    inertia = np.asarray(params.inertia_kg_m2)
    w = state.omega_rad_s
    omega = implicit(w + dt * (np.asarray(torque) - np.cross(w, inertia * w)) / inertia, dt * params.d2_kg_m2 / inertia)
    from ibvs_common.frames import quat_integrate

    return position, velocity, quat_integrate(state.quat, 0.5 * (w + omega), dt), omega


def test_the_plain_float_step_equals_its_numpy_reference():
    rng, params = np.random.default_rng(2), RigidBodyParams()
    for _ in range(300):
        state = RigidBodyState(rng.normal(0, 3, 3), rng.normal(0, 2, 3), quat_from_euler(*rng.uniform(-1, 1, 3)),
                               rng.normal(0, 3, 3))
        thrust, torque = float(rng.uniform(0, 20)), rng.normal(0, 0.05, 3)
        got = step(state, params, thrust, torque, 1e-3)
        for a, b in zip((got.position_m, got.velocity_m_s, got.quat, got.omega_rad_s),
                        _numpy_reference_step(state, params, thrust, torque, 1e-3)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_the_plain_float_mixer_equals_its_numpy_reference():
    mixer, rng = Mixer(limits=RotorLimits(0.0, 6.0)), np.random.default_rng(4)
    for _ in range(500):
        thrust, torque = float(rng.uniform(0, 30)), rng.normal(0, 0.5, 3)
        rotors, saturated = mixer.rotor_thrusts(thrust, torque)
        reference = np.linalg.inv(mixer.allocation.T) @ np.array([thrust, *torque])
        assert saturated == bool(reference.min() < 0.0 or reference.max() > 6.0)
        np.testing.assert_allclose(rotors, np.clip(reference, 0.0, 6.0), rtol=0, atol=1e-12)


def test_the_plant_stepping_on_floats_equals_the_state_functions_composed():
    """Plant._integrate runs step_floats / specific_force_floats on 13 floats and makes a
    RigidBodyState only when asked; the same flight through step(), ground_contact() and
    specific_force() on states, lift-off and touchdown included, must match it exactly."""
    from sitl_plant.config import PlantConfig
    from sitl_plant.ground import ground_contact
    from sitl_plant.plant import Plant

    plant = Plant(PlantConfig())
    params, gear, dt = plant.config.vehicle, plant.config.ground.gear_height_m, plant.step_s
    state, on_ground, imu = plant.state, plant.on_ground, Imu(plant.config.imu, seed=plant.config.seed)
    rng = np.random.default_rng(7)
    for k in range(1500):  # 0.4 s of lift (rolling a little), then a fall onto the gear
        thrust = 14.0 if k < 400 else 0.0
        torque = rng.normal(0.0, 0.002, 3)
        plant.advance_external(thrust, torque)
        after = step(state, params, thrust, torque, dt)
        after, contact = ground_contact(after, gear, on_ground)
        sample = imu.sample(after.omega_rad_s, specific_force(state, after, params, dt))
        state, on_ground = after, contact.on_ground
        for a, b in zip(plant.state_floats, state.floats()):
            assert a == b
        np.testing.assert_array_equal(plant.imu_sample.accel_m_s2, sample.accel_m_s2)
        assert plant.on_ground == on_ground
    assert len(plant.touchdown_speeds_m_s) == 1 and plant.touchdown_speeds_m_s[0] > 0.3
    np.testing.assert_array_equal(plant.state.position_m, state.position_m)
