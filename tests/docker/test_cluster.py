"""docker/compose.yaml's profile "cluster" on a real Docker engine: a Ray head and two workers from
the cluster image, and a 50-flight study run through them by the study service."""

import secrets
import subprocess

import pytest

from ibvs_sitl.study_table import read_csv

pytestmark = [pytest.mark.process, pytest.mark.docker]


def test_the_cluster_profile_runs_a_50_flight_study_on_two_worker_containers(project):
    p = project(RAY_AUTH_TOKEN=secrets.token_hex(32), STUDY="case6 --runs 25 --grid controller.k_spring=100,150 "
                                                             "--set case.duration_s=5 --no-progress")
    proc = p.compose("--profile", "cluster", "up", "--scale", "worker=2", "--abort-on-container-exit",
                     "--exit-code-from", "study", "ray-head", "worker", "study", timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "Ray cluster ray://ray-head:10001" in proc.stdout
    folder = next((p.runs / "studies").glob("sweep-case6-*"))
    rows = read_csv(folder / "results.csv")
    assert sorted(r["run"] for r in rows) == list(range(50)) and not any(r["error"] for r in rows)
    assert (folder / "results.parquet").is_file() and (folder / "summary.png").is_file()
    # the SITL pair's services are not part of the profile's run
    assert subprocess.run(["docker", "inspect", p.container("recorder")], capture_output=True).returncode != 0
