"""Config files: any TOML-ish text, and well-formed tables with hostile values, load to a valid
config or fail with a ConfigError/ValueError that says where, never another exception."""

import math

import tomli_w
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load_companion_config
from sitl_plant.config import load_plant_config
from tests.fuzz.conftest import fuzz

_SECTIONS = {
    "companion": {"mavlink": ["url", "system_id", "stream_interval_us", "autopilot", "signing_unsigned"],
                  "zenoh": ["mode", "connect", "encoding", "namespace"], "camera": ["fx_px", "fy_px", "width_px", "source"],
                  "target": ["z_star_m", "s_star"], "detection": ["threshold", "min_area_px", "max_area_px", "point_count"],
                  "output": ["mode", "thrust_max_n", "rate_gain_nm_s"], "failsafe": ["stale_hold_s", "stale_land_s", "fcu_timeout_s"],
                  "controller": ["k", "kappa", "gamma"], "clock": ["lockstep", "frame_wait_s", "frame_stamps"]},
    "plant": {"mavlink": ["urls", "gcs_urls", "autopilot"], "clock": ["mode", "step_s", "lockstep_timeout_s"],
              "telemetry": ["imu_rate_hz", "heartbeat_rate_hz"], "zenoh": ["listen", "mode"], "gps": ["latitude_deg"],
              "frames": ["encoding", "jpeg_quality"], "ground": ["gear_height_m"]},
}
_VALUES = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                    st.text(max_size=12), st.lists(st.one_of(st.floats(allow_nan=True), st.text(max_size=8), st.integers()), max_size=5),
                    st.sampled_from([0, -1, 300, math.inf, math.nan, "", "udpin:0.0.0.0:14540", "tcp/127.0.0.1:7447"]))


@st.composite
def config_text(draw, program):
    if draw(st.integers(0, 4)) == 0:
        return draw(st.text(max_size=200))
    tables = {}
    for _ in range(draw(st.integers(1, 4))):
        section = draw(st.sampled_from(sorted(_SECTIONS[program])))
        key = draw(st.sampled_from(_SECTIONS[program][section] + ["unknown_key"]))
        tables.setdefault(section, {})[key] = draw(_VALUES)
    return tomli_w.dumps(tables)


def _check(load, text, tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_text(text)
    try:
        load(path)
    except ValueError as exc:  # ConfigError is a ValueError
        assert str(exc)


@fuzz
@given(text=config_text("companion"))
def test_any_companion_config_loads_or_names_its_error(text, tmp_path_factory):
    _check(lambda p: load_companion_config(p, environ={}), text, tmp_path_factory)


@fuzz
@given(text=config_text("plant"))
def test_any_plant_config_loads_or_names_its_error(text, tmp_path_factory):
    _check(lambda p: load_plant_config(p), text, tmp_path_factory)
