"""The soak command: /proc sampling, the flatness verdict, and a short soak of both processes."""

import json
import os
import subprocess
import sys
import threading

import pytest

from ibvs_sitl.soak import flat, sample_process


def test_sample_process_reads_memory_descriptors_threads_and_cpu_of_a_live_process():
    """One file and one thread more between two samples. Earlier tests of the session may leave
    background threads (Zenoh's runtime, say) that open or close a descriptor of their own at any
    moment, so the exact +1 / +1 is asked of the first of five tries it holds in."""
    start = sample_process(os.getpid())
    ballast = bytearray(50_000_000)  # 50 MB touched: resident
    ballast[::4096] = b"\x01" * len(ballast[::4096])
    deltas = []
    for _ in range(5):
        before = sample_process(os.getpid())
        stop = threading.Event()
        worker = threading.Thread(target=stop.wait)
        worker.start()
        with open(os.devnull) as _:
            after = sample_process(os.getpid())
        stop.set()
        worker.join()
        deltas.append((after.fds - before.fds, after.threads - before.threads))
        if deltas[-1] == (1, 1):
            break
    assert deltas[-1] == (1, 1), deltas
    assert after.rss_mb - start.rss_mb > 45
    assert after.cpu_s >= before.cpu_s > 0
    del ballast


def test_flat_judges_memory_after_the_warm_up_only():
    times = [0, 10, 60, 70, 80, 90]
    assert flat(times, [50, 120, 121, 122, 119.5, 124], 60.0, 5.0) == (True, 3.0)
    ok, deviation = flat(times, [50, 120, 121, 122, 124, 127], 60.0, 5.0)
    assert not ok and deviation == 6.0


@pytest.mark.process
def test_a_short_soak_samples_both_processes_and_writes_its_report(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "soak", "--minutes", "0.25", "--every", "5", "--junk-hz", "50",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stderr.count("soak: t=") >= 3 and "ibvs-companion:" in proc.stderr and "fds" in proc.stderr
    folder = next(tmp_path.glob("case1-soak-*"))
    report = json.loads((folder / "soak.json").read_text())
    assert report["flat"] is True and len(report["samples"]) >= 3
    assert report["samples"][-1]["junk_sent"] > 100
    assert all(s["sitl-plant"]["rss_mb"] > 20 for s in report["samples"][1:])
    assert (folder / "soak.png").stat().st_size > 10_000
