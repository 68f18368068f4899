"""A study's flights through a local Ray cluster against the local process pool, on this host.

    python benchmarks/cluster_sweep.py [--runs 1000] [--sitl-runs 20]   (~20 min on 2 cores)

Flies ``--runs`` in-process Case 6 flights (30 s each, seeds 0..N-1) with ``ibvs-sitl sweep``
twice: through the local pool (one process per CPU), then with ``--cluster auto`` on a Ray head
started here with every CPU (``ray start --head``, loopback, a token of its own); then
``--sitl-runs`` two-process lockstep Case 1 flights through the same cluster. Prints the
reference workload (benchmarks/suite.py) and one table: wall time, flights a second, Ray's
overhead against the pool, and whether both tables agree to the digit.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from suite import machine, reference_us  # noqa: E402

from tests.ray_nodes import ray_cluster  # noqa: E402

CLI = [sys.executable, "-m", "ibvs_sitl.cli", "sweep"]


def _study(out: Path, args: list[str], env: dict | None = None) -> tuple[float, Path, str]:
    started = time.perf_counter()
    proc = subprocess.run([*CLI, *args, "--out", str(out)], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"sweep {' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall, next(out.glob("sweep-*")), proc.stdout


def _value(summary: str, key: str) -> str:
    return re.search(rf"^{key}\s+(\S+)$", summary, re.M).group(1)


def main() -> int:
    runs = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 1000
    sitl_runs = int(sys.argv[sys.argv.index("--sitl-runs") + 1]) if "--sitl-runs" in sys.argv else 20
    cpus = len(os.sched_getaffinity(0))
    print(f"machine: {machine()}")
    before = reference_us()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        study = ["case6", "--runs", str(runs)]
        wall, local, summary = _study(tmp / "local", study)
        rows.append((f"{runs} x case6 in process, local pool ({cpus} processes)", wall, runs, _value(summary, "converged"), "-"))
        with ray_cluster(head_cpus=cpus, temp_dir="/tmp/ray") as cluster:
            env = {**os.environ, **cluster.env}
            wall, on_ray, summary = _study(tmp / "ray", [*study, "--cluster", "auto"], env)
            same = (local / "results.csv").read_text() == (on_ray / "results.csv").read_text()
            rows.append((f"{runs} x case6 in process, --cluster auto ({cpus} CPUs)", wall, runs, _value(summary, "converged"),
                         "yes" if same else "NO"))
            wall, _, summary = _study(tmp / "sitl", ["case1", "--runs", str(sitl_runs), "--sitl", "--cluster", "auto"], env)
            rows.append((f"{sitl_runs} x case1 two-process lockstep SITL, --cluster auto", wall, sitl_runs,
                         _value(summary, "converged"), "-"))
    print(f"reference workload (1000 pure-Python float updates): {before:.1f} us before, {reference_us():.1f} us after")
    print("\n| study | wall (s) | flights / s | converged | table = local pool's |\n|---|---|---|---|---|")
    for name, wall, n, converged, same in rows:
        print(f"| {name} | {wall:.1f} | {n / wall:.2f} | {converged}/{n} | {same} |")
    print(f"\nRay's overhead on the in-process study: {100 * (rows[1][1] / rows[0][1] - 1):+.1f} % of the local pool's wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
