"""Bad configuration values are a ConfigError naming the table and the reason, never a traceback
later: each value below was accepted (or crashed) before it was checked."""

import subprocess
import sys

import pytest

from companion.config import load_companion_config
from ibvs_common.tomlconfig import ConfigError


@pytest.mark.parametrize("table, line, says", [
    ("camera", "fx_px = 0.0", "fx_px and fy_px must be finite and > 0"),
    ("camera", "width_px = 0", "width_px and height_px must be in 1-4096"),
    ("camera", "cx_px = inf", "must be finite"),
    ("target", "s_star = [0.0, 0.0, inf, 0.0]", "s_star must be 4 finite values"),
    ("target", "z_star_m = 0.0", "z_star_m and a_star must be finite and > 0"),
    ("output", "thrust_max_n = inf", "must be finite and > 0"),
    ("detection", "threshold = 300", "threshold in (0, 255)"),
    ("detection", "min_area_px = 50\nmax_area_px = 10", "min_area_px <= max_area_px"),
])
def test_a_bad_value_is_a_config_error_naming_its_table(tmp_path, table, line, says):
    path = tmp_path / "bad.toml"
    path.write_text(f"[{table}]\n{line}\n")
    with pytest.raises(ConfigError, match=table) as err:
        load_companion_config(path, environ={})
    assert says in str(err.value)


def test_a_directory_or_binary_file_as_config_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_companion_config(tmp_path, environ={})
    garbage = tmp_path / "garbage.toml"
    garbage.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_companion_config(garbage, environ={})


@pytest.mark.process
def test_teach_with_no_frames_and_a_directory_config_exit_2_without_traceback(tmp_path):
    for args in (["teach", "--out", str(tmp_path / "t.toml"), "--frames", "0"], ["--config", str(tmp_path)]):
        proc = subprocess.run([sys.executable, "-m", "companion.daemon", *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("line", ["step_s = 1.797693134862316e+305", "step_s = inf", "lockstep_timeout_s = nan"])
def test_a_huge_or_non_finite_plant_clock_is_a_config_error_not_an_overflow(tmp_path, line):
    from sitl_plant.config import load_plant_config

    path = tmp_path / "plant.toml"
    path.write_text(f"[clock]\n{line}\n")
    with pytest.raises(ConfigError, match="clock"):  # found by the long fuzz form: OverflowError before
        load_plant_config(path)
