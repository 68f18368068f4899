"""Under an external flight controller (ArduPilot's JSON interface, PX4's HIL) a flight is measured
from the release, and a real flight stack boots and arms in a different number of steps in each
run. The camera's frame clock, its frames' noise and lighting, and the noise of PX4's sensors count
from the release, so two runs released after boots of different lengths see the same flight."""

import tomllib
from pathlib import Path

import numpy as np

from sitl_plant.config import load_plant_config
from sitl_plant.plant import Plant
from sitl_plant.px4_hil_backend import sensor_noise

CASE1 = Path(__file__).parents[2] / "configs" / "cases" / "case1.toml"
CASE1_TAGS = CASE1.with_name("case1-tags.toml")  # shot and read noise, auto exposure
HOVER_N = 0.9 * 9.81


def _fly(boot_steps: int, flight_steps: int = 200) -> tuple[list[int], np.ndarray, int]:
    """Frames due (steps from the release), the state after ``flight_steps``, and the release step."""
    plant = Plant(load_plant_config(None, CASE1))
    for _ in range(boot_steps):  # disarmed, then spinning up below a tenth of the weight
        plant.release_if_spun_up(0.05 * HOVER_N)
        plant.advance_external(0.05 * HOVER_N, np.zeros(3))
    assert plant.held
    frames, release = [], None
    for _ in range(flight_steps):
        torque = np.array([0.002, -0.001, 0.0005])
        plant.release_if_spun_up(0.9 * HOVER_N)  # as the backends' step does, before the frame
        if release is None:
            release = plant.release_step
        if plant.frame_due():
            frames.append(plant.k - release)
        plant.advance_external(0.9 * HOVER_N, torque)
    return frames, np.array(plant.state_floats), release


def test_two_boots_of_different_lengths_fly_the_same_after_the_release():
    early, late = _fly(37), _fly(1234)
    assert early[2] == 37 and late[2] == 1234
    every = round(0.033 / 0.001)
    assert early[0] == late[0] == [0, every, 2 * every, 3 * every, 4 * every, 5 * every, 6 * every]  # one at the release
    np.testing.assert_array_equal(early[1], late[1])


def test_px4s_sensor_noise_repeats_per_step_from_the_release_and_differs_between_steps():
    held_a, held_b = sensor_noise(1, 400, None).normal(size=3), sensor_noise(1, 400, None).normal(size=3)
    np.testing.assert_array_equal(held_a, held_b)  # sent again at the same step: the same reading
    assert not np.array_equal(sensor_noise(1, 401, None).normal(size=3), held_a)  # PX4's stale checks need a change
    after_short_boot = sensor_noise(1, 37 + 10, 37).normal(size=3)
    after_long_boot = sensor_noise(1, 1234 + 10, 1234).normal(size=3)
    np.testing.assert_array_equal(after_short_boot, after_long_boot)
    assert not np.array_equal(sensor_noise(2, 47, 37).normal(size=3), after_short_boot)  # the seed matters


def _frames_after_release(boot_steps: int, frames: int = 3) -> list[np.ndarray]:
    """A noisy camera's first ``frames`` images from the release, frames taken during the boot too."""
    plant = Plant(load_plant_config(None, CASE1_TAGS, {"render": tomllib.loads(CASE1_TAGS.read_text())["render"]}))
    assert plant.renderer.settings.noisy and plant.auto_exposure is not None
    for _ in range(boot_steps):
        if plant.frame_due():
            plant.render()
        plant.advance_external(0.05 * HOVER_N, np.zeros(3))
    images = []
    while len(images) < frames:
        plant.release_if_spun_up(0.9 * HOVER_N)
        if plant.frame_due():
            images.append(plant.render().image)
        plant.advance_external(0.9 * HOVER_N, np.zeros(3))
    return images


def test_a_noisy_cameras_frames_from_the_release_do_not_depend_on_the_boot():
    early, late = _frames_after_release(37), _frames_after_release(1234)
    for a, b in zip(early, late):
        np.testing.assert_array_equal(a, b)  # shot and read noise, exposure and all
    assert not np.array_equal(early[0], early[1])  # the noise differs from frame to frame
