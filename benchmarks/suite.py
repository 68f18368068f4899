"""The performance suite: SITL real-time factors, frame -> features, control step, plant step.

    python benchmarks/suite.py [--quick]        (an idle machine; ~2 min, --quick ~40 s)

Prints the machine, then one table per benchmark, each row with its baseline measured in the same
run and the ratio to it:

* lockstep Case 1 (two processes, ``ibvs-sitl run``): 250 Hz (the default for body rates) and
  1 kHz setpoints on one CPU, and 250 Hz through the realistic camera (``benchmarks/case1-camera.toml``:
  lens, motion blur, noise, vignetting, a cloud, JPEG),
  against 1 kHz with the processes wherever the OS puts them (the old default), with the
  convergence each run reached (<= 5 cm and <= 0.02 rad by 20 s is the bar);
* in-process Case 1 at 1 kHz and 250 Hz (the default), against 1 kHz;
* frame -> features median / p99 at 320x240, 640x480 and 1280x720 (the companion's tracking
  extractor), against whole-image detection;
* fiducial markers at 640x480 (case1-tags): the companion's TagExtractor against whole-image
  ``cv2.aruco`` detection and the blob extractor, the realistic render, lockstep case1-tags;
* one control step (``ControlStep.step``, a new frame every 33rd call as at 30 Hz in 1 kHz) and
  one plant step (``Plant.advance`` in flight), against a fixed pure-Python workload timed here, so
  that the numbers of two machines compare.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from frame_features import SIZES, whole_and_tracked, whole_and_tracked_tags  # noqa: E402

from companion.control_step import ControlStep, ImuSample  # noqa: E402
from companion.vision import PointMeasurement  # noqa: E402
from ibvs_sitl.case import load_case, with_control_rate  # noqa: E402
from ibvs_sitl.closed_loop import simulate  # noqa: E402
from ibvs_sitl.run_configs import companion_config_for, plant_config_for  # noqa: E402
from ibvs_sitl.shipped import configs_dir  # noqa: E402
from sitl_plant.flight_controller import Mode, RateSetpoint  # noqa: E402
from sitl_plant.plant import Plant  # noqa: E402

CASE1 = configs_dir() / "cases" / "case1.toml"
CAMERA_CASE = Path(__file__).resolve().parent / "case1-camera.toml"


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import cv2

    return (f"{model}; {len(os.sched_getaffinity(0))} usable CPUs; {platform.python_implementation()} {platform.python_version()}; "
            f"numpy {np.__version__}; OpenCV {cv2.__version__}")


def reference_us() -> float:
    """A fixed pure-Python float workload (us): the unit that makes two machines' numbers compare."""
    def work():
        x, y, z = 0.1, 0.2, 0.3
        for _ in range(1000):
            x, y, z = 0.99 * x - 0.01 * y, 0.99 * y + 0.01 * z, 0.99 * z + 0.01 * x
        return x + y + z

    best = min(_time(work, 20) for _ in range(5))
    return best


def _time(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e6


def table(title: str, header: tuple[str, ...], rows: list[tuple]) -> None:
    print(f"\n{title}\n| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")


def lockstep(rate_hz: float, cpu: int | None, seconds: float, case: str = "case1") -> dict:
    with tempfile.TemporaryDirectory() as out:
        args = [sys.executable, "-m", "ibvs_sitl.cli", "run", case, "--json", "--no-progress", "--duration", str(seconds),
                "--control-rate", str(rate_hz), "--out", out]
        if cpu is not None:
            args += ["--cpu", str(cpu)]
        proc = subprocess.run(args, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)


def sitl_rows(seconds: float) -> list[tuple]:
    base = lockstep(1000, -1, seconds)
    rows = []
    for name, rate, cpu, case in (("1 kHz, placed anywhere (baseline)", 1000, -1, "case1"), ("1 kHz, one CPU", 1000, None, "case1"),
                                  ("250 Hz, one CPU (the default)", 250, None, "case1"),
                                  ("250 Hz, one CPU, the realistic camera (case1-camera.toml)", 250, None, str(CAMERA_CASE))):
        s = base if cpu == -1 else lockstep(rate, cpu, seconds, case)
        rows.append((name, f"{s['real_time_factor']:.2f}x", f"{s['real_time_factor'] / base['real_time_factor']:.2f}",
                     s["converged"], f"{100 * s['final_position_error_m']:.1f} cm", f"{s['final_yaw_error_rad']:.4f} rad"))
    return rows


def in_process_rows(seconds: float) -> list[tuple]:
    case = load_case(CASE1)
    case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=seconds))
    rtf = {}
    for rate in (1000, 250):
        started = time.perf_counter()
        run = simulate(with_control_rate(case, rate))
        rtf[rate] = seconds / (time.perf_counter() - started)
        rtf[f"err{rate}"] = float(run.position_error_m[-1])
    return [(f"{rate} Hz" + (" (baseline)" if rate == 1000 else " (the default)"), f"{rtf[rate]:.1f}x", f"{rtf[rate] / rtf[1000]:.2f}",
             f"{100 * rtf[f'err{rate}']:.1f} cm") for rate in (1000, 250)]


def frame_rows(count: int) -> list[tuple]:
    case = load_case(CASE1)
    rows = []
    for width, height in SIZES:
        _, _, _, whole, tracked = whole_and_tracked(case, width, height, count)
        rows.append((f"{width}x{height}", f"{tracked[0]:.3f} / {tracked[1]:.3f} ms", f"{whole[0]:.3f} / {whole[1]:.3f} ms",
                     f"{tracked[0] / whole[0]:.2f} / {tracked[1] / whole[1]:.2f}"))
    return rows


def marker_rows(count: int, seconds: float) -> list[tuple]:
    """case1-tags' AprilTags at 640x480: the companion's TagExtractor beside whole-image detection
    and the blob extractor at the same size; the realistic render; lockstep case1-tags."""
    whole, tracked, fallbacks, render = whole_and_tracked_tags(count)
    _, _, _, _, blobs = whole_and_tracked(load_case(CASE1), 640, 480, count)
    with tempfile.TemporaryDirectory() as out:
        proc = subprocess.run([sys.executable, "-m", "ibvs_sitl.cli", "run", "case1-tags", "--json", "--no-progress",
                               "--duration", str(seconds), "--out", out], capture_output=True, text=True, check=True)
    run = json.loads(proc.stdout)
    return [("tags, TagExtractor (tracked)", f"{tracked[0]:.2f} / {tracked[1]:.2f} ms", f"{fallbacks} whole-image fallbacks"),
            ("tags, whole-image cv2.aruco (baseline)", f"{whole[0]:.2f} / {whole[1]:.2f} ms", ""),
            ("discs, FeatureExtractor (tracked)", f"{blobs[0]:.2f} / {blobs[1]:.2f} ms", "case 1's discs at this size"),
            ("the plant's realistic render", f"{render[0]:.1f} / {render[1]:.1f} ms", "lens, blur (the poses its motion needs, 5 at most), noise"),
            (f"lockstep case1-tags, {seconds:g} s", f"{run['real_time_factor']:.2f}x real time",
             f"converged {run['converged']}, {100 * run['final_position_error_m']:.1f} cm")]


def step_rows(unit_us: float) -> list[tuple]:
    case = load_case(CASE1)
    control = ControlStep(companion_config_for(case))
    for _ in range(5):
        control.on_heartbeat(0.0, True, True)
    camera = case.camera
    pixels = camera.observe(case.landmarks.array, np.array([0.05, 0.0, 0.6]), case.goal.quat, 0.0, None)
    points = camera.to_normalized(pixels)
    quat, gyro, accel = np.array(case.goal.quat, float), np.zeros(3), np.array([0.0, 0.0, 9.81])
    k = [0]

    def control_step():
        k[0] += 1
        t_us = 1000 * k[0]
        control.on_heartbeat(t_us * 1e-6, True, True)
        control.step(ImuSample(t_us, gyro, accel), quat, PointMeasurement(points, t_us * 1000), False, k[0] // 33)

    plant = Plant(plant_config_for(case))
    plant.fc.armed, plant.fc.mode = True, Mode.OFFBOARD
    plant.fc.on_setpoint(RateSetpoint(np.zeros(3), 0.3679), 0.0)

    def plant_step():
        plant.fc.on_setpoint(RateSetpoint(np.zeros(3), 0.3679), plant.time_s)
        plant.advance()

    rows = []
    for name, fn in (("control step (ControlStep.step)", control_step), ("plant step (Plant.advance)", plant_step)):
        _time(fn, 2000)
        us = min(_time(fn, 5000) for _ in range(3))
        rows.append((name, f"{us:.1f} us", f"{us / unit_us:.3f}"))
    return rows


def main() -> int:
    quick = "--quick" in sys.argv[1:]
    print(f"machine: {machine()}")
    unit = reference_us()
    print(f"reference workload (1000 pure-Python float updates): {unit:.1f} us")
    table("lockstep Case 1, two processes (ibvs-sitl run)", ("setpoints", "real-time factor", "x baseline", "converged",
                                                              "final error", "final yaw"), sitl_rows(22.0))
    table("in-process Case 1 (ibvs-sitl run --in-process)", ("setpoints", "real-time factor", "x baseline", "final error"),
          in_process_rows(30.0 if not quick else 10.0))
    table("frame -> features, median / p99 (rendered Case 1 descent, 2 px noise)",
          ("size", "tracked (extractor)", "whole image (baseline)", "x baseline"), frame_rows(100 if quick else 300))
    table("fiducial markers at 640x480, median / p99 (case1-tags' descent from 3 m: lens, blur, noise, JPEG)",
          ("piece", "time", "note"), marker_rows(100 if quick else 300, 10.0 if quick else 20.0))
    table("per-step cost", ("piece", "time per call", "x reference workload"), step_rows(unit))
    return 0


if __name__ == "__main__":
    sys.exit(main())
