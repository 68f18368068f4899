"""``ibvs-sitl batch``: the paper's cases as two-process SITL runs in parallel, and the report.

Each case runs as ``ibvs-sitl run CASE --json`` in its own process (``--jobs``
at a time; each run is itself two processes). The report
(``docs/reproduction.md``) puts each claim of the paper's Section 6 beside the
measured numbers, with a verdict computed by a fixed rule stated in the table
(never tuned to pass), and links each run's figure (copied to ``docs/figures/``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import queue
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ibvs_sitl.shipped import configs_dir

__all__ = ["run_batch", "CLAIMS"]

CLAIMS = {
    "case1": "errors converge around 15 s",
    "case2": "less translational damping: under-damped, slower than Case 1",
    "case3": "no rotational damping: residual errors, a limit cycle from the 33 ms image period",
    "case4": "10 ms images remove that limit cycle (with Case 2's damping and no rate feedback)",
    "case5": "landmarks not below the goal: a little slower than Case 1",
    "case6": "2 px image noise: the vehicle's vibrations are smaller than the image's",
    "case7": "same height, with noise: image trajectories almost straight lines",
    "case1-level": "(beyond the paper) level mode with d1 = 0.05 kg/m: converged <= 15 s, residual <= 1 cm",
    "case1-clutter": "(beyond the paper) Case 1 over bright clutter under a passing cloud: converges as Case 1",
    "case1-tags": "(beyond the paper) AprilTags through a real camera's lens, blur, noise, JPEG and a cloud: converges",
    "case1-tags-level": "(beyond the paper) case1-tags flown by the level mode: converges",
}
REALISTIC_CAMERA = ("case1-clutter", "case1-tags", "case1-tags-level")
"""The cases of a real camera's eyes the batch runs beside the paper's (docs/camera.md)."""


def _run_one(case: Path, out: Path, duration_s: float | None, cpus: queue.Queue, control_rate_hz: float | None) -> dict:
    """One ``ibvs-sitl run`` on a CPU of its own (taken from ``cpus`` and given back)."""
    extra = [] if duration_s is None else ["--duration", str(duration_s)]
    if control_rate_hz is not None:
        extra += ["--control-rate", str(control_rate_hz)]
    cpu = cpus.get()
    try:
        proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", str(case), "--json", "--no-progress",
                               "--out", str(out), "--cpu", str(cpu), *extra], capture_output=True, text=True)
    finally:
        cpus.put(cpu)
    if proc.returncode != 0:
        return {"case": case.stem, "error": proc.stderr.strip().splitlines()[-12:]}
    summary = json.loads(proc.stdout)
    return {**summary, "folder": summary.pop("run_folder")}


def _telemetry(result: dict) -> dict:
    data = np.load(Path(result["folder"]) / "telemetry.npz")
    return {k: data[k] for k in data.files}


def _lateral_zero_crossings(tel: dict) -> int:
    """Sign changes of the x and y position errors larger than 1 cm in amplitude."""
    count = 0
    for axis in (0, 1):
        err = tel["position_m"][:, axis] - tel["goal_position_m"][axis]
        signs = np.sign(err[np.abs(err) > 0.01])
        count += int(np.sum(signs[1:] != signs[:-1]))
    return count


def _last(tel: dict, seconds: float = 10.0) -> np.ndarray:
    return tel["time_s"] >= tel["time_s"][-1] - seconds


def _straightness(tel: dict) -> float:
    """Largest distance of an image path from its start-end chord, over the chord length."""
    pts = tel["image_points"]
    if pts.ndim != 3 or len(pts) < 2:
        return math.nan
    from ibvs_sitl.figure import track_points

    pts = track_points(pts)
    worst = 0.0
    for k in range(pts.shape[1]):
        path = pts[:, k, :]
        a, b = path[0], path[-1]
        chord = b - a
        length = float(np.linalg.norm(chord))
        if length < 1e-9:
            continue
        rel = path - a
        dist = np.abs(rel[:, 0] * chord[1] - rel[:, 1] * chord[0]) / length
        worst = max(worst, float(dist.max()) / length)
    return worst


def _judge(results: dict[str, dict]) -> dict[str, tuple[str, str, str]]:
    """case -> (measured, verdict, rule)."""
    def t(name):
        r = results.get(name, {})
        return r.get("convergence_time_s") if r.get("converged") else None

    def fmt_t(v):
        return "not converged" if v is None else f"{v:.1f} s"

    def landed(name):
        """The failsafe landing of a run that lost its landmarks, if any."""
        events = results.get(name, {}).get("failsafe_events", [])
        return next((e for e in events if "disarmed" in e), None)

    out = {}
    tels = {name: _telemetry(r) for name, r in results.items() if "error" not in r}
    if "case1" in tels:
        t1 = t("case1")
        out["case1"] = (f"converged at {fmt_t(t1)}, residual {results['case1']['residual_p2p_m'] * 100:.1f} cm p-p",
                        "match" if t1 is not None and 10.0 <= t1 <= 20.0 else "no", "converged within 10-20 s")
    if "case2" in tels and "case1" in tels:
        t1, t2 = t("case1"), t("case2")
        z1, z2 = _lateral_zero_crossings(tels["case1"]), _lateral_zero_crossings(tels["case2"])
        slower = t2 is None or (t1 is not None and t2 > t1)
        diverged = results["case2"]["final_position_error_m"] > 0.5
        lost = landed("case2")
        out["case2"] = (f"{fmt_t(t2)}; {z2} lateral overshoots (Case 1: {z1}); final error "
                        f"{results['case2']['final_position_error_m']:.2f} m" + (f"; landmarks lost, failsafe landing ({lost})" if lost else ""),
                        "no (diverges)" if diverged or lost else "match" if slower and z2 > z1 else "no",
                        "slower than Case 1 and more lateral overshoots, without diverging")
    if "case3" in tels and "case1" in tels:
        r1, r3 = results["case1"]["residual_p2p_m"], results["case3"]["residual_p2p_m"]
        out["case3"] = (f"residual {r3 * 100:.1f} cm p-p (Case 1: {r1 * 100:.1f} cm), {fmt_t(t('case3'))}",
                        "match" if r3 > 2 * r1 else "no", "residual p-p over the last 10 s > 2x Case 1's")
    if "case4" in tels and "case3" in tels:
        r3, r4 = results["case3"]["residual_p2p_m"], results["case4"]["residual_p2p_m"]
        lost = landed("case4")
        out["case4"] = (f"residual {r4 * 100:.1f} cm p-p (Case 3: {r3 * 100:.1f} cm), {fmt_t(t('case4'))}"
                        + (f"; landmarks lost, failsafe landing ({lost})" if lost else ""),
                        "match" if r4 < r3 and t("case4") is not None else "no", "converged, residual below Case 3's")
    if "case5" in tels and "case1" in tels:
        t1, t5 = t("case1"), t("case5")
        out["case5"] = (f"{fmt_t(t5)} (Case 1: {fmt_t(t1)})",
                        "match" if t5 is not None and t1 is not None and t5 > t1 else "no", "converged, later than Case 1")
    if "case6" in tels:
        tel = tels["case6"]
        last = _last(tel)
        pos_sd = float(np.std(tel["position_m"][last, :2] - tel["goal_position_m"][:2], axis=0).max())
        feat = tel["features"][last, :2] - tel["s_star"][:2]
        feat_sd = float(np.std(feat, axis=0).max())
        out["case6"] = (f"position s.d. {pos_sd * 1000:.1f} mm vs image feature (x_n, y_n) s.d. {feat_sd * 1000:.1f} mm "
                        f"(last 10 s); {fmt_t(t('case6'))}",
                        "match" if pos_sd < feat_sd else "no", "lateral position s.d. < x_n, y_n s.d. (both m)")
    if "case7" in tels:
        s = _straightness(tels["case7"])
        out["case7"] = (f"image paths deviate at most {s * 100:.0f}% of their length from a straight line; {fmt_t(t('case7'))}",
                        "match" if s < 0.2 else "no", "largest deviation from the chord < 20% of its length")
    if "case1-level" in tels:
        r = results["case1-level"]
        tl = t("case1-level")
        out["case1-level"] = (f"converged at {fmt_t(tl)}, residual {r['residual_p2p_m'] * 1000:.2f} mm p-p",
                              "match" if tl is not None and tl <= 15.0 and r["residual_p2p_m"] <= 0.01 else "no",
                              "converged within 15 s, residual p-p <= 1 cm")
    for name in REALISTIC_CAMERA:
        if name in tels:
            r, tc = results[name], t(name)
            ok = tc is not None and r["final_position_error_m"] <= 0.05 and not r["failsafe_events"]
            out[name] = (f"converged at {fmt_t(tc)}, final error {r['final_position_error_m'] * 100:.1f} cm, frames used "
                         f"{r['frames_used']}/{r['frames_published']}, failsafes: {', '.join(r['failsafe_events']) or 'none'}",
                         "match" if ok else "no", "converged, final error <= 5 cm, no failsafe")
    for name, r in results.items():
        if "error" in r:
            out[name] = ("run failed: " + " / ".join(r["error"][-3:]), "no", "the run must finish")
    return out


def _report(results: dict[str, dict], verdicts: dict, report: Path, command: str, level_tables=None) -> None:
    figures = report.parent / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rates = sorted({r["control_rate_hz"] for r in results.values() if r.get("control_rate_hz")})
    at = " / ".join(f"{rate:g}" for rate in rates) or "?"
    lines = [
        "# Reproduction of the paper's Section 6",
        "",
        f"Generated by `{command}` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC "
        f"({platform.machine()}, {platform.python_implementation()} {platform.python_version()}). Every case is a "
        f"two-process lockstep SITL run (`sitl-plant` + `ibvs-companion`, body-rate setpoints at {at} Hz, the physics and "
        "the plant's rate loop at 1 kHz) of the case file; the verdict is "
        "the fixed rule in the last column, computed from the run's telemetry, not a judgement made afterwards.",
        "",
        "| case | paper's claim | measured | match | rule |",
        "|---|---|---|---|---|",
    ]
    for name in sorted(verdicts):
        measured, verdict, rule = verdicts[name]
        lines.append(f"| {name} | {CLAIMS.get(name, '-')} | {measured} | {verdict} | {rule} |")
    lines += ["", "## Runs", "",
              "| case | converged | t conv (s) | final error (m) | final yaw (rad) | residual p-p (m) | max tilt (rad) | frames used | wall (s) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name in sorted(results):
        r = results[name]
        if "error" in r:
            lines.append(f"| {name} | run failed | | | | | | | |")
            continue
        tc = "-" if r["convergence_time_s"] is None else f"{r['convergence_time_s']:.2f}"
        lines.append(f"| {name} | {r['converged']} | {tc} | {r['final_position_error_m']:.4f} | {r['final_yaw_error_rad']:.4f} | "
                     f"{r['residual_p2p_m']:.4f} | {r['max_tilt_rad']:.3f} | {r['frames_used']}/{r['frames_published']} | {r['wall_time_s']:.1f} |")
    if level_tables:
        comparison, sweep, robustness = level_tables
        lines += ["", "## Level mode against the paper's (in process)", "",
                  "Beyond the paper (`docs/level-mode.md`): the paper's mode with its d1 = 10 kg/m against the level mode "
                  "at d1 = 10, 0.05 and 0 kg/m; 2 px point noise in Case 6. In-process runs of the same cores "
                  "(`python -m ibvs_sitl.level_report`), rotors unlimited as in the cases, setpoints at the rate of the "
                  "command above (each case's own without `--control-rate`).", "", comparison, "",
                  "### Rotor saturation: how far each mode reaches", "",
                  "Rotors limited to 0-6 N each (24 N, thrust-to-weight 2.7, as `configs/plant.toml`); start at the given "
                  "height, offset diagonally, yaw 0.2 pi, goal Point A; paper mode with d1 = 10 and K = 100, level mode "
                  "with d1 = 0.05 and K = 20 and the bounded spring of case1-level.toml; run for 30 s + 2 s per metre of "
                  "height.", "", sweep, "",
                  "### Attitude bias, wind, a far start, image noise (in process)", "",
                  "The shipped cases of each, both modes (`docs/level-mode.md`): 0.3 deg of pitch bias in the reported "
                  "attitude; 3 m/s wind with Dryden turbulence and d1 = 0.05 kg/m; 20 m up and 5 m off on 0-6 N rotors; "
                  "2 px point noise.", "", robustness]
    lines += ["", "## Figures", ""]
    for name in sorted(results):
        if "error" not in results[name]:
            shutil.copy(Path(results[name]["folder"]) / "figure.png", figures / f"{name}.png")
            lines += [f"### {name}", "", f"![{name}](figures/{name}.png)", ""]
    existing = report.read_text() if report.exists() else ""
    notes_marker = "\n## Notes\n"
    notes = existing[existing.index(notes_marker):] if notes_marker in existing else ""
    report.write_text("\n".join(lines) + "\n" + notes)


def run_batch(cases: list[str], jobs: int, out: Path, report: Path, duration_s: float | None = None,
              control_rate_hz: float | None = None) -> int:
    """Run ``cases`` (default: Cases 1-7, case1-level and the realistic-camera cases) ``jobs`` at a time, each pair of processes
    on a CPU of its own while there are enough; write ``report``. Exit 0 if all ran."""
    shipped = configs_dir() / "cases"
    paths = [Path(c) for c in cases] or [*sorted(shipped.glob("case[1-7].toml")), shipped / "case1-level.toml",
                                         *(shipped / f"{name}.toml" for name in REALISTIC_CAMERA)]
    out.mkdir(parents=True, exist_ok=True)
    usable = sorted(os.sched_getaffinity(0))
    cpus: queue.Queue = queue.Queue()
    for i in range(max(1, jobs)):
        cpus.put(usable[-1 - i % len(usable)])
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = {p.stem: pool.submit(_run_one, p, out, duration_s, cpus, control_rate_hz) for p in paths}
        results = {}
        for name, future in futures.items():
            results[name] = future.result()
            r = results[name]
            status = r.get("error") or f"converged={r['converged']} t={r['convergence_time_s']} final={r['final_position_error_m']:.3f} m"
            print(f"{name}: {status}", file=sys.stderr)
    verdicts = _judge(results)
    report.parent.mkdir(parents=True, exist_ok=True)
    level_tables = None
    if not cases:
        from ibvs_sitl.level_report import level_tables as make_level_tables

        print("level-mode tables (in process) ...", file=sys.stderr)
        level_tables = make_level_tables(control_rate_hz)
    command = " ".join(["ibvs-sitl batch", *(Path(c).stem for c in cases),
                        *([] if control_rate_hz is None else [f"--control-rate {control_rate_hz:g}"])])
    _report(results, verdicts, report, command, level_tables)
    print(f"wrote {report}", file=sys.stderr)
    return 0 if all("error" not in r for r in results.values()) else 1
