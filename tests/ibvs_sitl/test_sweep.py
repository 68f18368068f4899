"""ibvs-sitl sweep: the variations of each run, and a small sweep end to end (worker processes, CSV, plot)."""

import csv
import math
import subprocess
import sys

import pytest

from ibvs_sitl.sweep import COLUMNS, SweepSpec, varied_case
from tests.conftest import ROOT


def test_each_run_is_varied_within_its_bounds_and_repeatable(case1):
    spec = SweepSpec(runs=50, seed=7, start_jitter_m=0.3, gain_jitter=0.2)
    for i in range(50):
        case, scale = varied_case(case1, spec, i)
        assert case.info.seed == 7 + i
        assert math.dist(case.start.position_m[:2], case1.start.position_m[:2]) <= 0.3 * math.sqrt(2)
        assert case.start.position_m[2] == case1.start.position_m[2]
        assert 0.8 <= scale <= 1.2
        assert case.controller.k_spring == tuple(scale * k for k in case1.controller.k_spring)
        assert case.controller.gamma == pytest.approx(scale * case1.controller.gamma)
    assert varied_case(case1, spec, 3) == varied_case(case1, spec, 3)
    assert varied_case(case1, SweepSpec(), 3)[0].start == case1.start  # no jitter asked: the case's start


@pytest.mark.parametrize("kwargs", [dict(runs=0), dict(start_jitter_m=-1.0), dict(gain_jitter=1.0)])
def test_bad_sweep_specs_are_refused(kwargs):
    with pytest.raises(ValueError):
        SweepSpec(**kwargs)


@pytest.mark.simulation
def test_a_small_sweep_writes_one_csv_row_per_run_and_a_plot(tmp_path):
    case = tmp_path / "short.toml"
    case.write_text(f'[case]\nbase = "{ROOT / "configs" / "cases" / "case6.toml"}"\nname = "short"\nduration_s = 3.0\n')
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "sweep", str(case), "--runs", "4",
                           "--start-jitter", "0.1", "--out", str(tmp_path), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    folder = next(tmp_path.glob("sweep-short-*"))
    with open(folder / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["run"]) for r in rows] == [0, 1, 2, 3] and tuple(rows[0]) == COLUMNS
    assert len({r["start_x_m"] for r in rows}) == 4  # each run from its own start
    assert (folder / "summary.png").stat().st_size > 10_000
    assert "runs" in proc.stdout and "wall_time_s" in proc.stdout
