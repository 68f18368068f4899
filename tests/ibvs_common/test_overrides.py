"""section.name=value settings: TOML values, a number over a list, grids split outside brackets, and
a setting written back reading the same value."""

import math

import pytest

from ibvs_common.overrides import apply_settings, format_setting, parse_setting, parse_values
from ibvs_common.tomlconfig import ConfigError


@pytest.mark.parametrize("text, expected", [
    ("controller.k_spring=5", ("controller.k_spring", 5)),
    ("case.duration_s=2.5", ("case.duration_s", 2.5)),
    ("start.position_m=[0.4, 0.5, 5.5]", ("start.position_m", [0.4, 0.5, 5.5])),
    ("frames.encoding=jpeg", ("frames.encoding", "jpeg")),
    ('frames.encoding="raw"', ("frames.encoding", "raw")),
    ("rotors.max_thrust_n=inf", ("rotors.max_thrust_n", math.inf)),
    ("render.vignetting=true", ("render.vignetting", True)),
])
def test_a_setting_reads_its_value_as_toml(text, expected):
    assert parse_setting(text) == expected


@pytest.mark.parametrize("text, message", [
    ("k_spring=5", "section.name"), ("a.b.c=5", "section.name"), ("controller.k_spring", "section.name=value"),
    ("controller.k_spring=", "no value"), ("controller.k_spring=[1, 2", "not a TOML value"),
])
def test_a_malformed_setting_is_a_config_error_naming_it(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_setting(text)


def test_a_grid_splits_on_commas_outside_brackets():
    assert parse_values("controller.k_spring=50,100,200") == ("controller.k_spring", (50, 100, 200))
    assert parse_values("wind.mean_m_s=[0,0,0],[2, 0, 0]") == ("wind.mean_m_s", ([0, 0, 0], [2, 0, 0]))


def test_a_number_over_a_list_sets_every_element_and_the_source_is_not_changed():
    data = {"controller": {"k_spring": [100.0, 100.0, 100.0], "gamma": 1.5}}
    out = apply_settings(data, [("controller.k_spring", 20), ("controller.gamma", 0.0), ("case.seed", 3)])
    assert out == {"controller": {"k_spring": [20, 20, 20], "gamma": 0.0}, "case": {"seed": 3}}
    assert data["controller"]["k_spring"] == [100.0, 100.0, 100.0]
    with pytest.raises(ConfigError, match="not a table"):
        apply_settings({"x": 1}, [("x.y", 2)])


@pytest.mark.parametrize("value", [0.1 + 0.2, [0.30000000000000004, -1e-17, 5.5], 7, "jpeg", True, [1] * 30, -math.inf])
def test_a_setting_written_back_reads_the_same_value_on_one_line(value):
    text = format_setting("a.b", value)
    assert "\n" not in text and parse_setting(text) == ("a.b", value)
