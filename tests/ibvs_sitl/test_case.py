"""Case files: all of Table 2 loads, bases merge, bad files give clear errors."""

import math

import numpy as np
import pytest

from ibvs_common.tomlconfig import ConfigError
from ibvs_sitl.case import load_case
from tests.conftest import CASES, ROOT


@pytest.mark.parametrize("n", range(1, 8))
def test_every_paper_case_loads_and_sees_all_landmarks_at_start_and_goal(n):
    case = load_case(CASES / f"case{n}.toml")
    assert case.info.name == f"case{n}"
    for pose in (case.start, case.goal):
        px = case.camera.observe(case.landmarks.array, np.array(pose.position_m), pose.quat)
        assert case.camera.in_view(px).all()


def test_desired_features_make_a_n_the_goal_height(case1):
    desired = case1.desired_features()
    assert desired.s_star[2] == pytest.approx(0.5)
    assert desired.z_star_m == pytest.approx(0.5)


def test_base_case_is_overridden_key_by_key():
    case4 = load_case(CASES / "case4.toml")
    assert case4.vehicle.d1_kg_m == 1.0 and case4.controller.gamma == 0.0
    assert case4.sensing.image_period_s == 0.010
    assert case4.vehicle.mass_kg == 0.9 and case4.controller.k_spring == (100.0, 100.0, 100.0)
    assert math.isinf(case4.rotors.max_thrust_n)


def _write(tmp_path, text):
    """A case on case1 with ``text`` added (a bare key belongs to ``[case]``)."""
    path = tmp_path / "bad.toml"
    path.write_text(f'[case]\nbase = "{CASES / "case1.toml"}"\n' + text)
    return path


@pytest.mark.parametrize(
    "text, message",
    [
        ("[vehicle]\nmass = 1.0\n", r"\[vehicle\] unknown key"),
        ("[vehicel]\nmass_kg = 1.0\n", "unknown section"),
        ('[vehicle]\nmass_kg = "heavy"\n', r"\[vehicle\] mass_kg: expected a number"),
        ("[vehicle]\nmass_kg = -1.0\n", r"\[vehicle\].*mass"),
        ("[camera]\noffset_flu_m = [0.0, 0.0]\n", "expected 3 values"),
        ("[sensing]\nnoise_px = nan\n", "NaN"),
        ("[landmarks]\npoints_m = [[0.0, 0.0, 0.0]]\n", "at least 3 landmarks"),
        ("[timing = 3\n", "invalid TOML"),
        ("[timing]\ncontrol_rate_hz = 300.0\n", r"\[timing\].*control_rate_hz must be the physics rate"),
        # the second review's bad values: each once a traceback, a hang or a folder outside --out
        ('name = "../../../x"\n', r"\[case\] name .* no path"),
        ("seed = -1\n", r"\[case\] seed"),
        ("[camera]\nwidth_px = 0\n", r"\[camera\] width_px"),
        ("[camera]\nwidth_px = 100000\n", r"\[camera\] width_px"),
        ("[camera]\nfx_px = -133.0\n", r"\[camera\] fx_px"),
        ("[landmarks]\npoints_m = [[0.1, 0.1, 0.0], [0.1, 0.1, 0.0], [0.1, 0.1, 0.0], [0.1, 0.1, 0.0]]\n", r"\[landmarks\].*no features"),
        ("[goal]\nposition_m = [0.0, 0.0, 0.0]\n", r"\[goal\].*above the landmarks"),
        ("[controller]\nk_spring = [1e308, 1e308, 1e308]\n", r"\[controller\] gains"),
        ("[start]\nyaw_rad = inf\n", r"\[start\].*finite"),
        ("[start]\nposition_m = [0.0, 0.0, 1e9]\n", r"\[start\] position_m"),
        ("[start]\nposition_m = [0.0, 0.0, -1.0]\n", r"\[start\].*below the ground"),
        ("[sensing]\nnoise_px = inf\n", r"\[sensing\].*noise_px"),
        ("[rotors]\narm_m = 0.0\n", r"\[rotors\] arm_m"),
        ("[rotors]\nmax_thrust_n = -1.0\n", r"\[rotors\].*max_thrust_n > 0"),
        ("[rotors]\nmin_thrust_n = 5.0\nmax_thrust_n = 1.0\n", r"\[rotors\].*min_thrust_n < max_thrust_n"),
        ("[landmarks]\npoints_m = [" + ", ".join(f"[{i * 1e-4:.4f}, {(i % 7) * 1e-3:.4f}, 0.0]" for i in range(5000)) + "]\n",
         r"\[landmarks\].*at most 64"),
        ('[landmarks]\nmarker = "qr"\n', r"\[landmarks\].*unknown marker family 'qr'"),
        ('[landmarks]\nmarker = "apriltag_36h11"\ntag_ids = [0, 1, 1, 2]\n', r"\[landmarks\].*distinct"),
        ('[camera]\ndistortion = [0.1, 0.0]\n', r"\[camera\].*plumb_bob distortion takes 4 or 5"),
        ("[render]\nexposure_s = 1.0\n", r"\[render\].*exposure_s"),
        ("[render]\nshutter = 1.0\n", r"\[render\] unknown key"),
        ('[frames]\nencoding = "ros2"\n', r"\[frames\] encoding of a case must be raw or jpeg"),
    ],
)
def test_bad_case_files_raise_config_error_naming_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_case(_write(tmp_path, text))


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_case(tmp_path / "nope.toml")


def test_plant_config_file_loads_and_rejects_unknown_keys(tmp_path):
    from sitl_plant.config import load_plant_config

    config = load_plant_config(ROOT / "configs" / "plant.toml")
    assert config.clock.mode == "realtime" and config.rotors.max_thrust_n == 6.0
    assert config.flight_controller.mass_kg == config.vehicle.mass_kg
    bad = tmp_path / "plant.toml"
    bad.write_text("[clock]\nmode = 'sometimes'\n")
    with pytest.raises(ConfigError, match="clock"):
        load_plant_config(bad)
    bad.write_text("[clock]\nstep_s = 0.0015\n")
    with pytest.raises(ConfigError, match="whole number of milliseconds"):
        load_plant_config(bad)
    bad.write_text("[weather]\nspeed = 3\n")
    with pytest.raises(ConfigError, match="unknown table"):
        load_plant_config(bad)


@pytest.mark.parametrize("text, message", [
    ("[flight_controller]\nthrust_max_n = inf\n", r"\[flight_controller\] thrust_max_n"),
    ("[flight_controller]\noffboard_loss_timeout_s = 0.0\n", r"\[flight_controller\] offboard_loss_timeout_s"),
    ("[frames]\njpeg_quality = 500\n", r"\[frames\] jpeg_quality"),
    ("[camera]\nwidth_px = 8000\nheight_px = 8000\n", r"\[camera\] width_px"),
    ("[rotors]\nmax_thrust_n = -1.0\n", r"\[rotors\]"),
])
def test_bad_plant_configs_raise_config_error_naming_the_key(tmp_path, text, message):
    from sitl_plant.config import load_plant_config

    path = tmp_path / "plant.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_plant_config(path)


def test_a_case_sets_the_plants_camera_model_and_the_companion_follows_it():
    from ibvs_sitl.run_configs import companion_config_for, plant_config_for

    case = load_case(CASES / "case1-tags.toml")
    plant, companion = plant_config_for(case), companion_config_for(case)
    assert plant.render.exposure_s == 0.008 and plant.render.lighting_steps == ((8.0, 0.5),) and plant.render.auto_exposure
    assert plant.render.landmark_radius_m == 0.05  # the SITL config's own value where the case is silent
    assert plant.frames.encoding == "jpeg" and companion.zenoh.encoding == "jpeg"
    assert companion.camera.distortion == plant.camera.distortion == (-0.20, 0.04, 0.0005, -0.0003, 0.0)
    assert (companion.detection.method, companion.detection.family, companion.detection.ids) == ("tags", "apriltag_36h11", (0, 1, 2, 3))
    plain = companion_config_for(load_case(CASES / "case1.toml"))
    assert plain.detection.method == "blobs" and plain.zenoh.encoding == "raw"


def test_the_benchmarks_realistic_case1_is_case1_through_the_camera_model():
    from ibvs_sitl.run_configs import plant_config_for

    camera_case, case1 = load_case(ROOT / "benchmarks" / "case1-camera.toml"), load_case(CASES / "case1.toml")
    plant = plant_config_for(camera_case)
    assert camera_case.landmarks == case1.landmarks and camera_case.start == case1.start
    assert plant.camera.distortion[0] == -0.20 and plant.render.exposure_s == 0.008 and plant.render.full_well_e == 6000.0
    assert plant.frames.encoding == "jpeg"
