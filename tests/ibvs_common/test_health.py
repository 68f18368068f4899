"""The status file and its check: ``kept_fresh`` keeps a process healthy through work that does not
update it (the recorder writing a run's figure and bag)."""

import json
import subprocess
import sys
import time

from ibvs_common.health import StatusFile, kept_fresh


def _check(path, max_age_s: float) -> int:
    return subprocess.run([sys.executable, "-m", "ibvs_common.health", str(path), "--max-age", str(max_age_s)],
                          capture_output=True).returncode


def test_kept_fresh_rewrites_the_status_while_its_block_runs_and_stops_after(tmp_path):
    path = tmp_path / "status.json"
    status = StatusFile(path, "test", period_s=0.2)
    stamps = []
    with kept_fresh(status, state="writing"):
        for _ in range(12):  # a block that never calls update, ~1.2 s
            time.sleep(0.1)
            if path.exists():
                stamps.append(json.loads(path.read_text())["wall_time"])
    assert json.loads(path.read_text())["state"] == "writing"
    assert len(set(stamps)) >= 3  # rewritten during the block, not only once
    last = path.stat().st_mtime_ns
    time.sleep(0.5)
    assert path.stat().st_mtime_ns == last  # the thread ended with the block


def test_the_check_fails_a_status_older_than_max_age_and_passes_a_fresh_one(tmp_path):
    path = tmp_path / "status.json"
    assert _check(path, 5) == 1  # none yet
    StatusFile(path, "test").update(state="ok")
    assert _check(path, 30) == 0
    path.write_text(json.dumps({"wall_time": time.time() - 60, "process": "test"}))
    assert _check(path, 30) == 1
