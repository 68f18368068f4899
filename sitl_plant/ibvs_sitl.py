"""``ibvs-sitl``: run a case closed loop and report it.

``ibvs-sitl run [CASE]`` runs the case (default ``configs/cases/case1.toml``)
with the in-process loop of :mod:`sitl_plant.closed_loop`, shows progress on
stderr, prints a summary table (or ``--json``: one JSON object on stdout), and
writes ``runs/<case>-<UTC time>/`` with ``telemetry.npz``, ``summary.json`` and
``figure.png``.

Exit codes: 0 the run finished (converged or not: see the summary), 2 bad
arguments or case file.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from tqdm import tqdm

from companion.tomlconfig import ConfigError
from sitl_plant.case import Case, load_case
from sitl_plant.closed_loop import Trajectory, simulate
from sitl_plant.figure import write_figure
from sitl_plant.metrics import summarize

__all__ = ["main", "run_case"]

DEFAULT_CASE = Path(__file__).resolve().parent.parent / "configs" / "cases" / "case1.toml"


def run_case(case: Case, out_root: Path, show_progress: bool = True) -> tuple[dict, Path, Trajectory]:
    """Simulate ``case``, write its run folder under ``out_root``; return (summary, folder, run)."""
    bar = tqdm(total=case.info.duration_s, unit="sim s", file=sys.stderr, disable=not show_progress,
               bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}{postfix}]")
    started = time.perf_counter()

    def progress(sim_time_s: float) -> None:
        elapsed = time.perf_counter() - started
        bar.update(sim_time_s - bar.n)
        bar.set_postfix_str(f"{sim_time_s / max(elapsed, 1e-9):.1f}x real time", refresh=False)

    run = simulate(case, progress)
    wall = time.perf_counter() - started
    bar.update(case.info.duration_s - bar.n)
    bar.close()
    summary = summarize(run, case.info.name, wall)

    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(out_root) / f"{case.info.name}-{stamp}"
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {f.name: getattr(run, f.name) for f in dataclasses.fields(run)}
    np.savez_compressed(folder / "telemetry.npz", **arrays)
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    desired = case.camera.normalized(case.landmarks.array, np.array(case.goal.position_m), case.goal.quat)
    write_figure(run, case.camera, desired, f"{case.info.name}: {case.info.description}", folder / "figure.png")
    return summary, folder, run


def format_table(summary: dict) -> str:
    """A two-column, human-readable table of a summary."""
    rows = []
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        elif isinstance(value, list):
            value = ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in value) or "none"
        rows.append((key, str(value)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ibvs-sitl", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one case closed loop")
    run.add_argument("case", nargs="?", default=str(DEFAULT_CASE), help="case file (default: Case 1)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("--duration", type=float, help="override the case duration (s)")
    run.add_argument("--out", default="runs", help="folder for run outputs (default: runs/)")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        case = load_case(args.case)
        if args.duration is not None:
            if not args.duration > 0:
                raise ConfigError("--duration must be > 0")
            case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=args.duration))
    except ConfigError as exc:
        print(f"ibvs-sitl: {exc}", file=sys.stderr)
        return 2
    summary, folder, _ = run_case(case, Path(args.out), show_progress=not args.no_progress and not args.json)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table(summary))
        print(f"\nwrote {folder}/ (telemetry.npz, summary.json, figure.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
