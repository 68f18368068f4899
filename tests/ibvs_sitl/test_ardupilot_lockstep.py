"""``ibvs-sitl run --flight-stack ardupilot --ardupilot-bin PATH`` in lockstep: ArduPilot's
companion link goes through the plant (:mod:`sitl_plant.mavlink_relay`), which holds each physics
answer until the companion's setpoint for ArduPilot's newest IMU sample is on its way to ArduPilot.

CI has no ArduPilot: the binary here is a scripted stand-in (``tests/peers/arducopter_standin.py``)
that takes ArduCopter's command line and does what the lockstep relies on in ArduPilot's SITL
loop order: the physics wait, then the MAVLink read and the streams due. It records, for each
IMU sample it sent, whether the companion's setpoint stamped with it was already on its socket
when the next physics line arrived. The real ArduCopter, by hand: docs/ardupilot.md.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

STANDIN = Path(__file__).parents[1] / "peers" / "arducopter_standin.py"


def _standin(tmp_path: Path) -> Path:
    binary = tmp_path / "arducopter"
    binary.write_text(f"#!{sys.executable}\nimport runpy, sys\nsys.argv[0] = {str(STANDIN)!r}\n"
                      f"runpy.run_path({str(STANDIN)!r}, run_name='__main__')\n")
    binary.chmod(0o755)
    return binary


def _fly(tmp_path: Path, binary: Path, *extra: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1", "--flight-stack", "ardupilot",
                           "--ardupilot-bin", str(binary), "--duration", "2", "--json", "--no-progress", *extra,
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    folder = Path(json.loads(proc.stdout)["run_folder"])
    return json.loads((folder / "ardupilot" / "standin.json").read_text())


def test_every_imu_sample_is_answered_before_ardupilots_next_step_and_two_runs_agree(tmp_path):
    binary = _standin(tmp_path)
    first = _fly(tmp_path / "1", binary)
    second = _fly(tmp_path / "2", binary)
    assert first["imu_sent"] >= 250 * 2  # 250 Hz for the 2 s after the release and the start before it
    assert first["answered_late"] == 0
    stamps = [s[0] for s in first["setpoints"]]
    # no setpoint only before the landmarks were found (the no-command answers) or once the run ended
    assert all(t // 1000 < stamps[0] or t // 1000 > stamps[-1] for t in first["unanswered_us"]), first["unanswered_us"]
    assert first["answered_in_time"] >= 250 * 2
    assert first["no_command_seen"] == 0  # the companion's no-command answers stay in the plant
    n = min(len(first["setpoints"]), len(second["setpoints"]))  # a run ends when the observer has seen its time
    assert n >= 250 * 2 and first["setpoints"][:n] == second["setpoints"][:n]  # values and the step each arrived at


def test_realtime_still_flies_with_the_companion_on_arducopters_link_directly(tmp_path):
    record = _fly(tmp_path, _standin(tmp_path), "--realtime")  # ArduPilot at --speedup 1, nothing held
    assert record["imu_sent"] >= 250 * 2
    # the companion answered ArduPilot's own samples: a second's worth at least, not a share of them (at
    # the wall clock a loaded host's companion answers the newest sample and skips those it is late
    # for: 670 of 1010 in a CI run with both cores busy)
    assert record["answered_in_time"] + record["answered_late"] >= 250
