"""ibvs-sitl sweep on this host's CPUs: what each run varies, the grid, the table as it grows
(CSV and Parquet), a row's command repeating its flight, --resume, a failed flight as a row, and
Ctrl-C keeping the table."""

import math
import re
import shlex
import signal
import subprocess
import sys
import time

import pytest

from ibvs_common.tomlconfig import ConfigError
from ibvs_sitl.study import COLUMNS, StudySpec, _variations, fly, plan
from ibvs_sitl.study_table import read_csv
from tests.conftest import ROOT

CLI = [sys.executable, "-m", "ibvs_sitl.cli"]


def _sweep(tmp_path, *args, timeout=300):
    return subprocess.run([*CLI, "sweep", *args, "--out", str(tmp_path), "--no-progress"], capture_output=True, text=True,
                          timeout=timeout)


def _folder(tmp_path):
    return next(tmp_path.glob("sweep-*"))


def test_each_run_is_varied_within_its_bounds_and_repeatable(case1):
    spec = StudySpec(cases=("case1",), runs=50, seed=7, start_jitter_m=0.3, gain_jitter=0.2)
    for flight in plan(spec):
        settings, start, scale = _variations(flight)
        drawn = dict(settings)
        assert drawn["case.seed"] == flight.seed == 7 + flight.run
        assert start == case1.start.position_m
        x, y, z = drawn["start.position_m"]
        assert math.dist((x, y), start[:2]) <= 0.3 * math.sqrt(2) and z == start[2]
        assert 0.8 <= scale <= 1.2
        assert drawn["controller.k_spring"] == [scale * k for k in case1.controller.k_spring]
        assert drawn["controller.gamma"] == pytest.approx(scale * case1.controller.gamma)
    assert _variations(plan(spec)[3]) == _variations(plan(spec)[3])
    plain = plan(StudySpec(cases=("case1",), runs=1))[0]
    assert dict(_variations(plain)[0]) == {"case.seed": 0}  # no jitter asked: the case's start and gains


def test_a_grid_is_the_cartesian_product_with_the_same_seeds_at_every_point():
    spec = StudySpec(cases=("case6", "case1"), runs=3, seed=10,
                     grid=(("controller.k_spring", (50, 100)), ("wind.mean_m_s", ([0, 0, 0], [2, 0, 0], [4, 0, 0]))))
    flights = plan(spec)
    assert len(flights) == spec.size == 2 * 2 * 3 * 3 and [f.run for f in flights] == list(range(36))
    points = {(f.case, f.grid_point[0][1], tuple(f.grid_point[1][1])) for f in flights}
    assert len(points) == 12
    for point in points:
        assert sorted(f.seed for f in flights if (f.case, f.grid_point[0][1], tuple(f.grid_point[1][1])) == point) == [10, 11, 12]
    assert spec.columns == ("run", "case", "controller.k_spring", "wind.mean_m_s", *COLUMNS[2:])


@pytest.mark.parametrize("kwargs", [dict(runs=0), dict(start_jitter_m=-1.0), dict(gain_jitter=1.0), dict(cases=()),
                                    dict(grid=(("case.seed", ()),)), dict(grid=(("a.b", (1,)), ("a.b", (2,))))])
def test_bad_study_specs_are_refused(kwargs):
    with pytest.raises(ValueError):
        StudySpec(**kwargs)


def test_a_spec_survives_its_json():
    spec = StudySpec(cases=("case6",), runs=2, grid=(("wind.mean_m_s", ([0, 0, 0], [2.5, 0, 0])),),
                     settings=(("case.duration_s", 4.0),), sitl=True)
    assert StudySpec.from_json(spec.to_json()) == spec


def test_a_case_value_that_does_not_load_is_a_failed_row_naming_the_reason():
    flight = plan(StudySpec(cases=("case6",), runs=1, grid=(("sensing.noise_px", (-1.0,)),)))[0]
    row = fly(flight)
    assert row["error"].startswith("bad case:") and "noise_px" in row["error"]
    assert row["converged"] is None and tuple(row) == ("run", "case", "sensing.noise_px", *COLUMNS[2:])


def test_an_unknown_case_is_refused_before_any_flight(tmp_path):
    with pytest.raises(ConfigError, match="no case"):
        plan(StudySpec(cases=("no-such-case",)))
    proc = _sweep(tmp_path, "no-such-case")
    assert proc.returncode == 2 and "no case 'no-such-case'" in proc.stderr


@pytest.mark.simulation
def test_a_small_grid_study_writes_the_table_twice_a_plot_and_commands_that_repeat_each_flight(tmp_path):
    proc = _sweep(tmp_path, "case6", "--runs", "2", "--grid", "controller.k_spring=100,150", "--grid", "sensing.noise_px=0,2",
                  "--start-jitter", "0.1", "--set", "case.duration_s=3")
    assert proc.returncode == 0, proc.stderr
    folder = _folder(tmp_path)
    rows = read_csv(folder / "results.csv")
    assert [r["run"] for r in rows] == list(range(8)) and not any(r["error"] for r in rows)
    assert {(r["controller.k_spring"], r["sensing.noise_px"]) for r in rows} == {(100, 0), (100, 2), (150, 0), (150, 2)}
    import pyarrow.parquet as pq

    table = pq.read_table(folder / "results.parquet")
    assert table.num_rows == 8 and table.column("final_position_error_m").to_pylist() == [r["final_position_error_m"] for r in rows]
    assert (folder / "summary.png").stat().st_size > 20_000
    # a row's command flies that run alone and prints the same numbers
    row = rows[5]
    alone = subprocess.run([*CLI, *shlex.split(row["command"])[1:], "--json", "--out", str(tmp_path / "alone")],
                           capture_output=True, text=True, timeout=120)
    assert alone.returncode == 0, alone.stderr
    import json

    summary = json.loads(alone.stdout)
    assert summary["final_position_error_m"] == row["final_position_error_m"]
    assert summary["max_tilt_rad"] == row["max_tilt_rad"]


@pytest.mark.simulation
def test_resume_flies_only_the_runs_the_table_lacks_and_the_table_is_the_same(tmp_path):
    args = ("case6", "--runs", "4", "--start-jitter", "0.2", "--set", "case.duration_s=2")
    assert _sweep(tmp_path, *args).returncode == 0
    folder = _folder(tmp_path)
    whole = (folder / "results.csv").read_text()
    lines = whole.splitlines(keepends=True)
    (folder / "results.csv").write_text("".join(lines[:3]) + lines[3][:40])  # two rows kept, a third torn mid-line
    proc = subprocess.run([*CLI, "sweep", "--resume", str(folder), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^flown_now\s+2$", proc.stdout, re.M)
    assert (folder / "results.csv").read_text() == whole
    refused = subprocess.run([*CLI, "sweep", "--resume", str(folder), "--runs", "9"], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "changes runs" in refused.stderr


@pytest.mark.process
def test_ctrl_c_stops_the_study_keeps_every_row_done_and_says_how_to_resume(tmp_path):
    proc = subprocess.Popen([*CLI, "sweep", "case6", "--runs", "200", "--set", "case.duration_s=6", "--out", str(tmp_path),
                             "--jobs", "2", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not any(len(read_csv(f)) >= 2 for f in tmp_path.glob("sweep-*/results.csv")):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    folder = _folder(tmp_path)
    assert f"--resume {folder}" in err
    rows = read_csv(folder / "results.csv")
    assert 2 <= len(rows) < 200 and not any(r["error"] for r in rows)
    assert (folder / "results.parquet").is_file()
    # the rows kept are whole rows of the study, in run order after the table was closed
    assert [r["run"] for r in rows] == sorted(r["run"] for r in rows)


@pytest.mark.process
def test_a_sitl_study_flies_each_run_as_two_processes_in_lockstep(tmp_path):
    case = tmp_path / "short.toml"
    case.write_text(f'[case]\nbase = "{ROOT / "configs" / "cases" / "case1.toml"}"\nname = "short"\nduration_s = 3.0\n')
    proc = _sweep(tmp_path, str(case), "--runs", "2", "--sitl", "--jobs", "2", timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "two-process lockstep SITL" in proc.stdout
    rows = read_csv(_folder(tmp_path) / "results.csv")
    assert len(rows) == 2 and not any(r["error"] for r in rows)
    assert all(r["command"].startswith(f"ibvs-sitl run {case} --seed") for r in rows)
    assert rows[0]["final_position_error_m"] == pytest.approx(rows[1]["final_position_error_m"], abs=0.05)
