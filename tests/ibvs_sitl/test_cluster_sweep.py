"""ibvs-sitl sweep --cluster against a real Ray cluster: a head and a worker started by ``ray start``
as separate processes on loopback; the same study's table as the local pool's, to the digit, and a
worker killed mid-study losing no flight."""

import subprocess
import sys
import time

import pytest

from ibvs_sitl.study_table import read_csv
from tests.ray_nodes import ray_cluster

pytestmark = pytest.mark.process

ray = pytest.importorskip("ray", reason="the cluster extra: pip install -e '.[test]' installs Ray")

STUDY = ["case6", "--runs", "10", "--grid", "controller.k_spring=100,150", "--start-jitter", "0.2", "--gain-jitter", "0.1",
         "--set", "case.duration_s=4", "--no-progress"]


def _sweep(out, *extra, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "sweep", *STUDY, "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=timeout, env=env)


def _env(cluster):
    import os

    return {**os.environ, **cluster.env}


@pytest.fixture(scope="module")
def cluster():
    with ray_cluster() as c:
        c.add_worker()
        yield c


@pytest.fixture(scope="module")
def local_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    proc = _sweep(out)
    assert proc.returncode == 0, proc.stderr
    return next(out.glob("sweep-case6-*"))


@pytest.mark.parametrize("via", ["gcs", "ray client"])
def test_a_20_flight_study_on_a_ray_head_and_worker_gives_the_local_pools_table_to_the_digit(cluster, local_table, tmp_path, via):
    # the GCS address from this host, a node of the cluster; Ray Client's from anywhere
    address = cluster.address if via == "gcs" else cluster.client_address
    on_cluster = _sweep(tmp_path, "--cluster", address, env=_env(cluster))
    assert on_cluster.returncode == 0, on_cluster.stderr
    assert f"Ray cluster {address}" in on_cluster.stdout
    table = next(tmp_path.glob("sweep-case6-*"))
    assert len(read_csv(local_table / "results.csv")) == 20
    # every digit of every row, the commands included
    assert (table / "results.csv").read_text() == (local_table / "results.csv").read_text()
    import pyarrow.parquet as pq

    assert pq.read_table(table / "results.parquet").equals(pq.read_table(local_table / "results.parquet"))


KILL_STUDY = ["case6", "--runs", "4", "--grid", "controller.k_spring=100,150", "--set", "case.duration_s=30", "--no-progress"]
"""8 flights of 30 s (2 s wall each on an idle 2-core host, 0.5 s for the 8 s ones): a flight the
kill takes has seconds left, not the few ms of a race."""


@pytest.mark.parametrize("retries", [3, 0])
def test_a_worker_killed_mid_study_loses_no_flight_and_without_retries_its_flights_are_failed_rows(cluster, tmp_path, retries):
    worker = cluster.add_worker()  # one more worker, killed as a flight starts on it
    proc = subprocess.Popen([sys.executable, "-m", "ibvs_sitl.cli", "sweep", *KILL_STUDY, "--out", str(tmp_path),
                             "--cluster", cluster.address, "--max-retries", str(retries)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(cluster))
    try:
        # as a flight starts, not while one is seen under way: that one may end before the kill lands
        # (CI saw it: no flight lost); an idle worker's loss loses nothing either
        cluster.wait_for_a_start(worker, "fly", timeout_s=300)
        cluster.kill(worker)
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rows = read_csv(next(tmp_path.glob("sweep-*/results.csv")))
    assert sorted(r["run"] for r in rows) == list(range(8))  # the study ends with every row
    failed = [r["error"] for r in rows if r["error"]]
    if retries:
        assert proc.returncode == 0 and not failed, err
    else:  # the flights the kill took are failed rows that say so (exit 1: a run failed)
        assert proc.returncode == 1 and failed and all("lost on the cluster" in e for e in failed), (failed, err)


def test_no_cluster_at_the_address_is_a_clear_error_not_a_wait(tmp_path):
    from tests.processes import free_tcp_port

    port = free_tcp_port()
    proc = _sweep(tmp_path, "--cluster", f"127.0.0.1:{port}", timeout=60)
    assert proc.returncode == 2
    assert f"--cluster 127.0.0.1:{port}: nothing answers there" in proc.stderr


def test_without_ray_installed_the_error_names_the_extra(tmp_path):
    # the interpreter told that ray cannot be imported, as where the extra is not installed
    code = ("import sys; sys.modules['ray'] = None\nfrom ibvs_sitl.cli import main\n"
            f"sys.exit(main(['sweep', 'case6', '--runs', '1', '--cluster', 'auto', '--out', {str(tmp_path)!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "pip install 'ibvs-companion[cluster]'" in proc.stderr
