"""Two questions about the paper's Section 6, answered in its own conditions (in process, torque at
1 kHz, ideal projections: :data:`~ibvs_sitl.closed_loop.PAPER_CONDITIONS`).

* :func:`damping_readings`: Table 2's damping column, as our copy of the text prints it ("(100,
  0.5)" for Case 1, "(10.0, 0.5)" for Case 2), against the reading the cases use (d1 = 10 and 1):
  which reproduces the paper's "converge around 15 s" and Case 2's slower, under-damped motion.
* :func:`case1_residual`: what Case 1's 3.6 cm "residual" over the last 10 s is made of: the
  same run longer, with images every 1 ms instead of 33 ms, and the attitude's vibration.
* :func:`case3_vibration`: what sustains Case 3's attitude vibration and whether Case 4's faster
  images remove it: Cases 3 and 4 with their image period changed, and with the torque loop at
  half its rate.
* :func:`case5_axes`: Cases 1 and 5 (the same 5 m of height, down and up) taken apart by axis:
  when the height error and the lateral error each settle, and how far the lateral error swings.
* :func:`case7_noise`: Case 7's image paths against the image noise: at 5.5 m the four points
  span ~12 px, and 2 px of noise on each is a sixth of that.

``python -m ibvs_sitl.paper_studies`` prints the tables (~1 min).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from ibvs_sitl.batch import lateral_zero_crossings, straightness, torque_pp
from ibvs_sitl.case import Case, load_case
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import convergence_time, residual_p2p
from ibvs_sitl.shipped import configs_dir
from ibvs_sitl.trajectory import Trajectory

__all__ = ["damping_readings", "case1_residual", "case3_vibration", "case5_axes", "case7_noise", "dominant_hz",
           "spring_hz", "torque_pp_between"]


def _case(name: str) -> Case:
    return load_case(configs_dir() / "cases" / f"{name}.toml")


def _with(case: Case, d1: float | None = None, image_period_s: float | None = None, duration_s: float | None = None,
          control_period_s: float | None = None, record_every: int | None = None) -> Case:
    if control_period_s is not None or record_every is not None:
        t = case.timing
        case = dc.replace(case, timing=dc.replace(t, control_period_s=control_period_s or t.control_period_s,
                                                  record_every=record_every or t.record_every))
    if d1 is not None:
        case = dc.replace(case, vehicle=dc.replace(case.vehicle, d1_kg_m=d1))
    if image_period_s is not None:
        case = dc.replace(case, sensing=dc.replace(case.sensing, image_period_s=image_period_s))
    if duration_s is not None:
        case = dc.replace(case, info=dc.replace(case.info, duration_s=duration_s))
    return case


def _telemetry(run: Trajectory) -> dict:
    """The run's arrays as its ``telemetry.npz`` holds them, for the report's measures."""
    return {f.name: getattr(run, f.name) for f in dc.fields(run)}


def _error_at(run: Trajectory, t_s: float) -> float:
    i = min(int(np.searchsorted(run.time_s, t_s)), len(run.time_s) - 1)
    return float(np.linalg.norm(run.position_m[i] - run.goal_position_m))


def damping_readings() -> str:
    """The markdown table of both readings of Table 2's damping, Cases 1 and 2."""
    rows = ["| reading | case | d1 (kg/m) | converged at | error at 15 s | final error (30 s) | lateral overshoots |",
            "|---|---|---|---|---|---|---|"]
    for reading, d1s in (("the cases' (a decimal point lost)", {"case1": 10.0, "case2": 1.0}),
                         ("as printed", {"case1": 100.0, "case2": 10.0})):
        for name, d1 in d1s.items():
            run = simulate(_with(_case(name), d1=d1), paper_conditions=True)
            t = convergence_time(run)
            rows.append(f"| {reading} | {name} | {d1:g} | {'not converged' if t is None else f'{t:.1f} s'} | "
                        f"{_error_at(run, 15.0) * 100:.1f} cm | {_error_at(run, run.time_s[-1]) * 100:.1f} cm | {lateral_zero_crossings(_telemetry(run))} |")
    return "\n".join(rows)


def case1_residual() -> str:
    """The markdown table of Case 1's residual, taken apart."""
    rows = ["| Case 1, paper conditions | error at 20 / 25 / 30 s | position p-p, last 10 s | roll/pitch torque p-p, last 10 s |",
            "|---|---|---|---|"]
    for label, case in (("as the case is (30 s, 33 ms images)", _case("case1")),
                        ("images every 1 ms", _with(_case("case1"), image_period_s=0.001)),
                        ("flown for 60 s", _with(_case("case1"), duration_s=60.0)),
                        ("Case 3 (gamma = 0), for comparison", _case("case3"))):
        run = simulate(case, paper_conditions=True)
        errors = " / ".join(f"{_error_at(run, t) * 100:.2f}" for t in (20.0, 25.0, 30.0))
        rows.append(f"| {label} | {errors} cm | {residual_p2p(run) * 100:.2f} cm | {torque_pp(_telemetry(run)) * 1000:.1f} mN m |")
    return "\n".join(rows)


def dominant_hz(run: Trajectory, axis: int = 0, after_s: float = 20.0) -> float:
    """The strongest frequency (Hz) of the body torque about ``axis`` (FLU) after ``after_s`` (a
    run recorded at every physics step, so nothing above its Nyquist rate is folded down)."""
    keep = run.time_s >= after_s
    x = run.torque_nm[keep, axis] - run.torque_nm[keep, axis].mean()
    freqs = np.fft.rfftfreq(len(x), float(np.median(np.diff(run.time_s))))
    return float(freqs[1 + np.abs(np.fft.rfft(x))[1:].argmax()])


def torque_pp_between(run: Trajectory, start_s: float, end_s: float) -> float:
    """The larger peak-to-peak (N m) of the roll and pitch torque from ``start_s`` to ``end_s`` (s)."""
    keep = (run.time_s >= start_s) & (run.time_s <= end_s)
    return float(np.ptp(run.torque_nm[keep, :2], axis=0).max())


def spring_hz(case: Case) -> float:
    """The virtual spring's own frequency about roll (Hz): sqrt(K_x / I_xx) / (2 pi), the tilt loop
    with no rate feedback (gamma = 0) and no drag."""
    return float(np.sqrt(case.controller.k_spring[0] / case.vehicle.inertia_kg_m2[0]) / (2 * np.pi))


def case3_vibration() -> str:
    """The markdown table of Case 3's and Case 4's attitude vibration against the image period and
    the torque loop's period: roll/pitch torque p-p over 10-20 s and over the last 10 s (the same:
    sustained), and its frequency."""
    rows = ["| paper conditions | images every | torque held | torque p-p, 10-20 s | torque p-p, last 10 s | frequency |",
            "|---|---|---|---|---|---|"]
    for label, name, image_s, control_s in (("Case 3 as it is", "case3", None, None), ("Case 3", "case3", 0.010, None),
                                            ("Case 3", "case3", 0.001, None), ("Case 3, torque loop at 500 Hz", "case3", None, 0.002),
                                            ("Case 4 as it is", "case4", None, None), ("Case 4", "case4", 0.033, None),
                                            ("Case 1 (gamma = 1.5), for comparison", "case1", None, None)):
        case = _with(_case(name), image_period_s=image_s, control_period_s=control_s, record_every=1)
        run = simulate(case, paper_conditions=True)
        rows.append(f"| {label} | {case.sensing.image_period_s * 1e3:g} ms | {case.timing.control_period_s * 1e3:g} ms | "
                    f"{torque_pp_between(run, 10.0, 20.0) * 1000:.1f} mN m | "
                    f"{torque_pp(_telemetry(run)) * 1000:.1f} mN m | {dominant_hz(run):.0f} Hz |")
    return "\n".join(rows)


def _settled_at(time_s: np.ndarray, error_m: np.ndarray, tolerance_m: float) -> float | None:
    """First time (s) after which ``|error_m|`` stays within ``tolerance_m``; None if it ends outside."""
    outside = np.flatnonzero(np.abs(error_m) > tolerance_m)
    if outside.size and outside[-1] == len(time_s) - 1:
        return None
    return float(time_s[0] if outside.size == 0 else time_s[outside[-1] + 1])


def case5_axes(tolerance_m: float = 0.05) -> str:
    """The markdown table of Cases 1 and 5 by axis: when the height error (world z) and the lateral
    error (world x-y distance) each settle within ``tolerance_m`` (m), and the lateral error at
    8 s and at the end."""
    rows = [f"| paper conditions | converged at | height settled (< {tolerance_m * 100:g} cm) | lateral settled (< {tolerance_m * 100:g} cm) "
            "| lateral error at 8 s | lateral error at 30 s |", "|---|---|---|---|---|---|"]
    fmt = lambda t: "never" if t is None else f"{t:.1f} s"  # noqa: E731
    for name in ("case1", "case5"):
        run = simulate(_with(_case(name), duration_s=30.0), paper_conditions=True)
        error = run.position_m - run.goal_position_m
        lateral = np.linalg.norm(error[:, :2], axis=1)
        rows.append(f"| {name} | {fmt(convergence_time(run))} | {fmt(_settled_at(run.time_s, error[:, 2], tolerance_m))} | "
                    f"{fmt(_settled_at(run.time_s, lateral, tolerance_m))} | {lateral[np.searchsorted(run.time_s, 8.0)] * 100:.1f} cm | "
                    f"{lateral[-1] * 100:.1f} cm |")
    return "\n".join(rows)


def case7_noise() -> str:
    """The markdown table of Case 7 at 0, 0.5 and 2 px of point noise."""
    rows = ["| Case 7, paper conditions | image paths (0.5 s average): largest deviation / chord | converged at | final error |",
            "|---|---|---|---|"]
    for noise in (0.0, 0.5, 2.0):
        case = _case("case7")
        run = simulate(dc.replace(case, sensing=dc.replace(case.sensing, noise_px=noise)), paper_conditions=True)
        t = convergence_time(run)
        rows.append(f"| {noise:g} px{' (the case)' if noise == case.sensing.noise_px else ''} | "
                    f"{straightness(_telemetry(run)) * 100:.0f}% | {'not converged' if t is None else f'{t:.1f} s'} | "
                    f"{_error_at(run, run.time_s[-1]) * 100:.1f} cm |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(damping_readings())
    print()
    print(case1_residual())
    print()
    print(case3_vibration())
    print()
    print(case5_axes())
    print()
    print(case7_noise())
