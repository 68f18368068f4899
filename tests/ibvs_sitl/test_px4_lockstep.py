"""``ibvs-sitl run --flight-stack px4 --px4-build DIR`` in lockstep: PX4's onboard link goes through
the plant (:mod:`sitl_plant.mavlink_relay`), the companion's IMU and attitude come from the plant,
and each step waits until the companion's setpoint has been read by PX4 (a TIMESYNC barrier).

CI has no PX4: the build here is a scripted stand-in (``tests/peers/px4_standin.py``) with PX4's
command line, its simulator exchange and a MAVLink receiver thread of its own, as PX4 has. It
records the clock at which its receiver read each setpoint, and whether the setpoint for the step
before had been read when each HIL_SENSOR came. The real PX4, by hand: docs/px4.md.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

STANDIN = Path(__file__).parents[1] / "peers" / "px4_standin.py"


def _build(tmp_path: Path) -> Path:
    """A folder that looks like PX4's ``build/px4_sitl_default`` to ``ibvs-sitl``, the stand-in as ``bin/px4``."""
    build = tmp_path / "px4_sitl_default"
    (build / "etc" / "init.d-posix" / "airframes").mkdir(parents=True)
    (build / "bin").mkdir()
    binary = build / "bin" / "px4"
    binary.write_text(f"#!{sys.executable}\nimport runpy, sys\nsys.argv[0] = {str(STANDIN)!r}\n"
                      f"runpy.run_path({str(STANDIN)!r}, run_name='__main__')\n")
    binary.chmod(0o755)
    return build


def _fly(tmp_path: Path, build: Path, *extra: str) -> tuple[dict, str, dict]:
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--px4-build", str(build),
                           "--duration", "2", "--json", "--no-progress", *extra, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    folder = Path(summary["run_folder"])
    return (json.loads((folder / "px4" / "instance" / "standin.json").read_text()),
            (folder / "plant.log").read_text() + (folder / "companion.log").read_text(), summary)


def test_each_setpoint_is_read_by_px4_before_its_next_step_and_two_runs_agree(tmp_path):
    build = _build(tmp_path)
    first, logs, summary = _fly(tmp_path / "1", build)
    second, _, _ = _fly(tmp_path / "2", build)
    assert first["answered_late"] == 0 and first["answered_in_time"] >= 250 * 2  # 250 Hz for 2 s and more
    for stamp_ms, read_at_us, *_ in first["setpoints"]:
        assert read_at_us // 1000 == stamp_ms  # read while PX4's clock was still at its sample's step
    assert first["timesyncs"] >= first["answered_in_time"]  # the barrier after each answer
    assert "replaced" in logs and "'replaced': 0," not in logs  # PX4's own samples stayed in the plant
    assert "1.0" not in {f"{s[4]:.1f}" for s in first["setpoints"]}  # nor did its marked roll rate steer anything
    # every frame of the 2 s from the release, the one at the release too, was used, and counted once
    assert summary["frames_used"] == summary["frames_published"] == 2 * 30 + 1, summary
    n = min(len(first["setpoints"]), len(second["setpoints"]))  # a run ends when the observer has seen its time
    assert n >= 250 * 2 and first["setpoints"][:n] == second["setpoints"][:n]  # values and the clock each was read at


def test_realtime_still_flies_with_the_companion_on_px4s_link_directly(tmp_path):
    record, logs, _ = _fly(tmp_path, _build(tmp_path), "--realtime")
    assert record["answered_in_time"] + record["answered_late"] >= 250  # the companion answered PX4's own samples
    assert "relayed" not in logs
