"""Real-time factor of a Case 1 run: in process, and as the two-process lockstep SITL (both outputs).

usage: python benchmarks/sitl_throughput.py [SIM_SECONDS]   (default 10; run on an idle machine)
"""

import json
import subprocess
import sys
import tempfile
import time

from ibvs_sitl.case import load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.shipped import configs_dir


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    case = load_case(configs_dir() / "cases" / "case1.toml")
    import dataclasses

    case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=seconds))
    started = time.perf_counter()
    simulate(case)
    rows = [("in-process", seconds / (time.perf_counter() - started))]
    for mode in ("rates", "torque"):
        with tempfile.TemporaryDirectory() as out:
            proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "--json", "--no-progress",
                                   "--output-mode", mode, "--duration", str(seconds), "--out", out],
                                  capture_output=True, text=True, check=True)
        rows.append((f"sitl lockstep ({mode})", json.loads(proc.stdout)["real_time_factor"]))
    print(f"| run ({seconds:g} s of Case 1) | real-time factor |\n|---|---|")
    for name, rtf in rows:
        print(f"| {name} | {rtf:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
