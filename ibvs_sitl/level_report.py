"""The level mode against the paper's, in process: the comparison, the saturation sweep, the robustness table.

All run :func:`ibvs_sitl.closed_loop.simulate` (the same cores as the two
processes, no I/O; landmark points with Gaussian noise, no blob rendering),
the runs of all three tables in one pool on both cores, longest first.
``python -m ibvs_sitl.level_report [--control-rate HZ]`` prints the three
markdown tables; ``ibvs-sitl batch`` puts them into ``docs/reproduction.md``
(at its ``--control-rate``, if given).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from concurrent.futures import ProcessPoolExecutor

from ibvs_sitl.case import Case, load_case, with_control_rate
from sitl_plant.world import Pose
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import convergence_time, residual_p2p
from ibvs_sitl.shipped import configs_dir

__all__ = ["comparison_jobs", "comparison_table", "sweep_jobs", "sweep_table", "robustness_jobs", "robustness_table",
           "measure_all", "level_tables"]

CASES = configs_dir() / "cases"
ROTOR_LIMITS_N = (0.0, 6.0)  # per rotor, as configs/plant.toml: 24 N total, thrust-to-weight 2.7


def _with(case: Case, d1: float | None = None, limits: tuple[float, float] | None = None, start: Pose | None = None,
          duration_s: float | None = None) -> Case:
    if d1 is not None:
        case = dataclasses.replace(case, vehicle=dataclasses.replace(case.vehicle, d1_kg_m=d1))
    if limits is not None:
        case = dataclasses.replace(case, rotors=dataclasses.replace(case.rotors, min_thrust_n=limits[0], max_thrust_n=limits[1]))
    if start is not None:
        case = dataclasses.replace(case, start=start)
    if duration_s is not None:
        case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=duration_s))
    return case


def _measure(case: Case) -> dict:
    run = simulate(case)
    t = convergence_time(run)
    return {"converged": t is not None, "t": t, "residual": residual_p2p(run), "peak_thrust": float(run.thrust_n.max()),
            "max_tilt": float(run.tilt_rad.max()), "final": float(run.position_error_m[-1]), "diverged": run.diverged,
            "saturated": float(run.saturated.mean()), "frames_lost": int(run.frames_dropped)}


def measure_all(jobs: list[tuple], control_rate_hz: float | None = None) -> list[tuple]:
    """Run the case (last item) of every job, on both cores, the longest first (so that no core waits
    alone at the end), at ``control_rate_hz`` if given; returns (job labels..., metrics) in job order."""
    cases = [job[-1] if control_rate_hz is None else with_control_rate(job[-1], control_rate_hz) for job in jobs]
    order = sorted(range(len(cases)), key=lambda i: -cases[i].info.duration_s)
    with ProcessPoolExecutor(max_workers=2) as pool:
        done = dict(zip(order, pool.map(_measure, [cases[i] for i in order])))
    return [(*job[:-1], done[i]) for i, job in enumerate(jobs)]


def comparison_jobs() -> list[tuple[str, str, float, Case]]:
    """(case, mode, d1, case to run): paper at d1 = 10 and level at d1 = 10, 0.05, 0 for Cases 1, 5, 6."""
    jobs = []
    for n in (1, 5, 6):
        jobs.append((f"case{n}", "paper", 10.0, _with(load_case(CASES / f"case{n}.toml"), d1=10.0)))
        for d1 in (10.0, 0.05, 0.0):
            jobs.append((f"case{n}", "level", d1, _with(load_case(CASES / f"case{n}-level.toml"), d1=d1)))
    return jobs


def _t(r: dict) -> str:
    return f"{r['t']:.1f}" if r["converged"] else ("diverged" if r["diverged"] else f"no ({r['final']:.2f} m)")


def comparison_table(rows) -> str:
    lines = ["| case | mode | d1 (kg/m) | convergence (s) | residual p-p (m) | peak thrust (N) | max tilt (rad) |",
             "|---|---|---|---|---|---|---|"]
    for name, mode, d1, r in rows:
        lines.append(f"| {name} | {mode} | {d1:g} | {_t(r)} | {r['residual']:.4f} | {r['peak_thrust']:.1f} | {r['max_tilt']:.2f} |")
    return "\n".join(lines)


def sweep_jobs(heights=(5.5, 10.0, 15.0, 20.0, 30.0), offsets=(0.5, 2.0, 5.0)) -> list[tuple[str, float, float, Case]]:
    """(mode, height, offset, case to run): start (offset, offset, height) with yaw 0.2 pi -> Point A,
    rotors limited to 0-6 N each."""
    jobs = []
    for mode, path, d1 in (("paper", CASES / "case1.toml", 10.0), ("level", CASES / "case1-level.toml", 0.05)):
        base = load_case(path)
        for h in heights:
            for off in offsets:
                case = _with(base, d1=d1, limits=ROTOR_LIMITS_N, start=Pose((off / math.sqrt(2), off / math.sqrt(2), h), 0.2 * math.pi),
                             duration_s=30.0 + 2.0 * h)
                jobs.append((mode, h, off, case))
    return jobs


def sweep_table(rows) -> str:
    lines = ["| mode | start height (m) | lateral offset (m) | convergence (s) | max tilt (rad) | saturated steps | frames without every landmark |",
             "|---|---|---|---|---|---|---|"]
    for mode, h, off, r in rows:
        lines.append(f"| {mode} | {h:g} | {off:g} | {_t(r)} | {r['max_tilt']:.2f} | {r['saturated'] * 100:.1f}% | {r['frames_lost']} |")
    return "\n".join(lines)


ROBUSTNESS_CASES = ("case1-bias", "case1-bias-level", "case1-wind", "case1-wind-level", "case-far", "case-far-level",
                    "case6", "case6-level")


def robustness_jobs() -> list[tuple[str, Case]]:
    """(case name, case to run): the shipped bias, wind, far-start and noise cases, both modes."""
    return [(name, load_case(CASES / f"{name}.toml")) for name in ROBUSTNESS_CASES]


def robustness_table(rows) -> str:
    lines = ["| case | mode | convergence (s) | final error (cm) | residual p-p (cm) | peak thrust (N) | max tilt (rad) | saturated steps | frames without every landmark |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows:
        mode = "level" if name.endswith("-level") else "paper"
        lines.append(f"| {name} | {mode} | {_t(r)} | {r['final'] * 100:.2f} | {r['residual'] * 100:.2f} | {r['peak_thrust']:.1f} | "
                     f"{r['max_tilt']:.2f} | {r['saturated'] * 100:.1f}% | {r['frames_lost']} |")
    return "\n".join(lines)


def level_tables(control_rate_hz: float | None = None) -> tuple[str, str, str]:
    """The comparison, sweep and robustness tables (markdown), their runs in one pool."""
    parts = (comparison_jobs(), sweep_jobs(), robustness_jobs())
    rows = measure_all([job for part in parts for job in part], control_rate_hz)
    a, b = len(parts[0]), len(parts[0]) + len(parts[1])
    return comparison_table(rows[:a]), sweep_table(rows[a:b]), robustness_table(rows[b:])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m ibvs_sitl.level_report", description="The level-mode tables, in markdown.")
    parser.add_argument("--control-rate", type=float, metavar="HZ", help="every run's setpoint rate (default: each case's)")
    print("\n\n".join(level_tables(parser.parse_args().control_rate)))
