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

from ibvs_sitl.closed_loop import PAPER_CONDITIONS
from ibvs_sitl.shipped import configs_dir

__all__ = ["run_batch", "judge", "lateral_zero_crossings", "torque_pp", "straightness", "CLAIMS", "PAPER_CASES",
           "REALISTIC_CAMERA"]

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
PAPER_CASES = tuple(f"case{n}" for n in range(1, 8))
"""The paper's own cases: each also runs in its conditions (``--paper-conditions``)."""
REALISTIC_CAMERA = ("case1-clutter", "case1-tags", "case1-tags-level")
"""The cases of a real camera's eyes the batch runs beside the paper's (docs/camera.md)."""


def _run_one(case: Path, out: Path, duration_s: float | None, cpus: queue.Queue, control_rate_hz: float | None,
             paper: bool = False) -> dict:
    """One ``ibvs-sitl run`` on a CPU of its own (taken from ``cpus`` and given back); ``paper``:
    in the paper's conditions (in process, ``--paper-conditions``)."""
    extra = [] if duration_s is None else ["--duration", str(duration_s)]
    if paper:
        extra += ["--paper-conditions"]
    elif control_rate_hz is not None:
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


def lateral_zero_crossings(tel: dict) -> int:
    """Sign changes of the x and y position errors larger than 1 cm in amplitude."""
    count = 0
    for axis in (0, 1):
        err = tel["position_m"][:, axis] - tel["goal_position_m"][axis]
        signs = np.sign(err[np.abs(err) > 0.01])
        count += int(np.sum(signs[1:] != signs[:-1]))
    return count


def _last(tel: dict, seconds: float = 10.0) -> np.ndarray:
    return tel["time_s"] >= tel["time_s"][-1] - seconds


def torque_pp(tel: dict) -> float:
    """The attitude's vibration: the larger peak-to-peak (N m) of the roll and pitch torque over
    the last 10 s (the slow tail of the convergence moves the torque by far less)."""
    return float(np.ptp(tel["torque_nm"][_last(tel), :2], axis=0).max())


STRAIGHTNESS_SMOOTHING_S = 0.5
"""Case 7's image paths are judged after a moving average over this long (15 frames at 30 Hz):
the paper plots paths through 2 px of noise on a motion of a few tens of px, and the noise, not
the path, made the raw paths' largest deviation."""


def straightness(tel: dict) -> float:
    """Largest distance of an image path, averaged over :data:`STRAIGHTNESS_SMOOTHING_S`, from its
    start-end chord, over the chord length."""
    pts = tel["image_points"]
    if pts.ndim != 3 or len(pts) < 2:
        return math.nan
    from ibvs_sitl.figure import track_points

    pts = track_points(pts)
    times = tel["image_time_s"]
    frames = max(1, int(round(STRAIGHTNESS_SMOOTHING_S / max(float(np.median(np.diff(times))), 1e-6)))) if len(times) > 1 else 1
    if len(pts) > frames:
        kernel = np.ones(frames) / frames
        pts = np.stack([np.stack([np.convolve(pts[:, k, i], kernel, mode="valid") for i in range(2)], axis=1)
                        for k in range(pts.shape[1])], axis=1)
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


def judge(results: dict[str, dict], tels: dict[str, dict] | None = None) -> dict[str, tuple[str, str, str]]:
    """case -> (measured, verdict, rule), from the runs' summaries and telemetry (the arrays of
    their ``telemetry.npz``; None: read from each run's folder)."""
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
    if tels is None:
        tels = {name: _telemetry(r) for name, r in results.items() if "error" not in r}
    if "case1" in tels:
        t1 = t("case1")
        out["case1"] = (f"converged at {fmt_t(t1)}, residual {results['case1']['residual_p2p_m'] * 100:.1f} cm p-p",
                        "match" if t1 is not None and 10.0 <= t1 <= 20.0 else "no", "converged within 10-20 s")
    if "case2" in tels and "case1" in tels:
        t1, t2 = t("case1"), t("case2")
        z1, z2 = lateral_zero_crossings(tels["case1"]), lateral_zero_crossings(tels["case2"])
        slower = t2 is None or (t1 is not None and t2 > t1)
        diverged = results["case2"]["final_position_error_m"] > 0.5
        lost = landed("case2")
        out["case2"] = (f"{fmt_t(t2)}; {z2} lateral overshoots (Case 1: {z1}); final error "
                        f"{results['case2']['final_position_error_m']:.2f} m" + (f"; landmarks lost, failsafe landing ({lost})" if lost else ""),
                        "no (diverges)" if diverged or lost else "match" if slower and z2 > z1 else "no",
                        "slower than Case 1 and more lateral overshoots, without diverging")
    if "case3" in tels and "case1" in tels:
        v1, v3 = torque_pp(tels["case1"]), torque_pp(tels["case3"])
        r1, r3 = results["case1"]["residual_p2p_m"], results["case3"]["residual_p2p_m"]
        out["case3"] = (f"torque vibration {v3 * 1000:.1f} mN m p-p (Case 1: {v1 * 1000:.1f}); position residual "
                        f"{r3 * 100:.1f} cm p-p (Case 1: {r1 * 100:.1f} cm), {fmt_t(t('case3'))}",
                        "match" if v3 > 2 * v1 else "no", "roll/pitch torque p-p over the last 10 s > 2x Case 1's")
    if "case4" in tels and "case3" in tels:
        v3, v4 = torque_pp(tels["case3"]), torque_pp(tels["case4"])
        lost = landed("case4")
        out["case4"] = (f"torque vibration {v4 * 1000:.1f} mN m p-p (Case 3: {v3 * 1000:.1f}), {fmt_t(t('case4'))}"
                        + (f"; landmarks lost, failsafe landing ({lost})" if lost else ""),
                        "match" if v4 < v3 and t("case4") is not None else "no", "converged, torque p-p below Case 3's")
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
        s = straightness(tels["case7"])
        out["case7"] = (f"image paths (0.5 s average) deviate at most {s * 100:.0f}% of their length from a straight line; "
                        f"{fmt_t(t('case7'))}",
                        "match" if s < 0.2 else "no", "largest deviation of the 0.5 s-averaged path from its chord < 20% of its length")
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


def _report(results: dict[str, dict], verdicts: dict, report: Path, command: str, level_tables=None,
            paper_results: dict | None = None, paper_verdicts: dict | None = None, studies=None) -> None:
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
        f"Each of the paper's cases also runs in **the paper's conditions** (`ibvs-sitl run CASE --paper-conditions`): "
        f"{PAPER_CONDITIONS}. That run gives the claim's verdict; the SITL run says what a real vehicle's loop "
        "(a 320 x 240 camera's view, body rates at the setpoint rate through a rate loop, the companion's failsafes) "
        "makes of it. The same rule judges both.",
        "",
        "| case | paper's claim | paper conditions: measured | match | realistic SITL: measured | match | rule |",
        "|---|---|---|---|---|---|---|",
    ]
    paper_verdicts = paper_verdicts or {}
    for name in sorted(set(verdicts) | set(paper_verdicts)):
        measured, verdict, rule = verdicts.get(name, ("not run", "-", ""))
        p_measured, p_verdict, p_rule = paper_verdicts.get(name, ("-", "-", rule))
        lines.append(f"| {name} | {CLAIMS.get(name, '-')} | {p_measured} | {p_verdict} | {measured} | {verdict} | {rule or p_rule} |")
    if studies:
        damping, residual, vibration, axes, noise = studies
        lines += ["", "## Table 2's damping column, both readings (paper conditions)", "",
                  "Our copy of the text prints the damping (d1, d2) as \"(100, 0.5)\" for Case 1 and \"(10.0, 0.5)\" for "
                  "Case 2; the cases use d1 = 10 and 1. Read as printed, Case 1 (d1 = 100 kg/m) has not converged after "
                  "30 s: the drag alone makes its 5 m descent take that long. The paper says it converges around 15 s. "
                  "Case 2 read as printed is the cases' Case 1, so it would be no slower than Case 1. The cases' "
                  "reading gives the 15 s, and a Case 2 that is slower and overshoots more. The text lost a decimal "
                  "point in both entries (`python -m ibvs_sitl.paper_studies`).", "", damping, "",
                  "## Case 1's residual, taken apart (paper conditions)", "",
                  "The summary's `residual_p2p_m` is the peak-to-peak position error over the last 10 s. For Case 1 that "
                  "is the tail of the convergence, not an oscillation: the error still falls from 2.1 cm at 20 s to 1.0 cm "
                  "at 30 s; flown for 60 s, the same measure gives 1.25 cm. Images every 1 ms instead of 33 ms change "
                  "the tail little, but remove the attitude's small vibration: the torque's peak-to-peak in the last 10 s "
                  "goes from 7 mN m to under 0.1. So the paper's Case 1 converges \"to zero\" as its figures show, at "
                  "the scale of its plots. Case 3's limit cycle is in the attitude: 12 times Case 1's torque vibration "
                  "at the same position tail. The rules of Cases 3 and 4 judge that vibration.", "", residual, "",
                  "## Case 3's limit cycle and Case 4's faster images (paper conditions)", "",
                  "With gamma = 0 nothing damps the tilt but the rotational drag, and the virtual spring (K = 100 N m on "
                  "the roll inertia of 1.2e-3 kg m^2) is an oscillator of its own: sqrt(K / I) / 2 pi = 46 Hz. That is "
                  "the vibration of Cases 3 and 4: 43-45 Hz, as large over 10-20 s as over the last 10 s, so sustained, "
                  "not decaying. The image period does not set it: with images every 33, 10 and 1 ms Case 3 keeps 83, 70 "
                  "and 78 mN m p-p. The torque loop does: held for 2 ms instead of 1 ms (physics and torque at 500 Hz), "
                  "the vibration doubles to 171 mN m. A torque held through its step lags the 46 Hz motion, which feeds "
                  "the mode energy; the quadratic drag d2 |w| w takes it out, and the two balance at one amplitude. So "
                  "the limit cycle the paper names is there, but in this model it is the 1 kHz torque loop's, not the "
                  "33 ms images'. Case 4's 10 ms images therefore cannot remove it: they take it from Case 3's 83 to "
                  "73 mN m (-12 %), and Case 4 flown with 33 ms images has 90 (-19 %). Case 1's rate feedback "
                  "(gamma = 1.5 N m s, twice the 0.69 that damps the spring critically, 2 sqrt(K I)) leaves no such "
                  "mode: its 7 mN m are a broadband ripple, whose strongest line is what the table shows. These runs record every physics "
                  "step (`python -m ibvs_sitl.paper_studies`); the table of verdicts reads the 10 ms record, which "
                  "under-samples a 45 Hz wave and gives smaller peak-to-peaks.", "", vibration, "",
                  "## Case 5 against Case 1, axis by axis (paper conditions)", "",
                  "Case 5 flies Case 1 backwards: the same 5 m of height, up instead of down. The height feature `a_n` "
                  "is the height itself, and the spring, the gravity-compensated thrust and the drag act alike up "
                  "and down, so the height error settles at the same time both ways (about 12.4 s). That height is "
                  "what the 5 cm rule waits for, so by the rule Case 5 is not slower. The paper's explanation, a "
                  "goal more sensitive to the image error, is there in the lateral motion: at 5.5 m the tilt loop "
                  "has a margin of 2 (k against m g a_n) where at 0.5 m it has about 20, and Case 5's lateral "
                  "error takes nearly twice as long to settle, is ten times Case 1's at 8 s and ends larger. So \"a little bit slower\" holds "
                  "for the lateral error and cannot hold for the convergence of the whole position, which the "
                  "height sets in both cases.", "", axes, "",
                  "## Case 7's image paths and the image noise (paper conditions)", "",
                  "Case 7 flies from Point B to Point C at the same height, 5.5 m. From there the four landmarks (Case 1's "
                  "layout, 0.48 m across) span about 12 px, and the paper's 2 px of noise is a sixth of that. The noise "
                  "moves `a_n`, the height feature, by up to +-2 m, and the vehicle wanders 0.4-0.8 m in height. Its "
                  "image paths are then the noise's, even averaged over 0.5 s. Without noise, the same case converges in "
                  "5.3 s along paths within 15 % of a straight line. So the paper's \"almost straight lines\" cannot hold "
                  "with 2 px of noise on points this close together: its landmarks must have spread wider in the image. "
                  "The case keeps Case 1's layout, and the verdict says what that layout gives.", "", noise]
    lines += ["", "## Runs", "",
              "| case | converged | t conv (s) | final error (m) | final yaw (rad) | residual p-p (m) | max tilt (rad) | frames used | wall (s) |",
              "|---|---|---|---|---|---|---|---|---|"]
    runs = [(name, results[name]) for name in sorted(results)]
    runs += [(f"{name} (paper conditions)", r) for name, r in sorted((paper_results or {}).items())]
    for name, r in runs:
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
            paper = (paper_results or {}).get(name)
            if paper and "error" not in paper:
                shutil.copy(Path(paper["folder"]) / "figure.png", figures / f"{name}-paper-conditions.png")
                lines += [f"{name} in the paper's conditions:", "", f"![{name}, paper conditions](figures/{name}-paper-conditions.png)", ""]
    existing = report.read_text() if report.exists() else ""
    notes_marker = "\n## Notes\n"
    notes = existing[existing.index(notes_marker):] if notes_marker in existing else ""
    report.write_text("\n".join(lines).rstrip("\n") + "\n" + notes)  # one blank line before the notes, run after run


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
        paper_futures = {p.stem: pool.submit(_run_one, p, out, duration_s, cpus, control_rate_hz, True)
                         for p in paths if p.stem in PAPER_CASES}
        results, paper_results = {}, {}
        for into, label, pending in ((results, "", futures), (paper_results, " (paper conditions)", paper_futures)):
            for name, future in pending.items():
                into[name] = r = future.result()
                status = r.get("error") or f"converged={r['converged']} t={r['convergence_time_s']} final={r['final_position_error_m']:.3f} m"
                print(f"{name}{label}: {status}", file=sys.stderr)
    verdicts, paper_verdicts = judge(results), judge(paper_results)
    report.parent.mkdir(parents=True, exist_ok=True)
    level_tables = studies = None
    if not cases:
        from ibvs_sitl.level_report import level_tables as make_level_tables
        from ibvs_sitl.paper_studies import case1_residual, case3_vibration, case5_axes, case7_noise, damping_readings

        print("level-mode tables (in process) ...", file=sys.stderr)
        level_tables = make_level_tables(control_rate_hz)
        print("Table 2's damping readings and Case 1's residual (in process) ...", file=sys.stderr)
        studies = (damping_readings(), case1_residual(), case3_vibration(), case5_axes(), case7_noise())
    command = " ".join(["ibvs-sitl batch", *(Path(c).stem for c in cases),
                        *([] if control_rate_hz is None else [f"--control-rate {control_rate_hz:g}"])])
    _report(results, verdicts, report, command, level_tables, paper_results, paper_verdicts, studies)
    print(f"wrote {report}", file=sys.stderr)
    return 0 if all("error" not in r for r in results.values()) else 1
