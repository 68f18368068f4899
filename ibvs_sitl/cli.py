"""``ibvs-sitl``: closed-loop SITL runs of the paper's cases, and their reproduction report.

``ibvs-sitl run [CASE]`` (a shipped case by name, e.g. ``case6``, or a case
file; default ``case1``) starts
``sitl-plant`` and ``ibvs-companion`` as separate processes (lockstep, free
loopback ports, Zenoh peer to peer or ``--zenoh-router``), shows progress on
stderr (sim time, real-time factor), prints a summary table (``--json``: one
JSON object on stdout) and writes ``runs/<case>-<mode>-<UTC time>/`` with
``telemetry.npz``, ``summary.json``, ``figure.png`` and both processes' logs.
``--in-process`` runs the same case in one process without I/O (fast; for
spot checks). ``ibvs-sitl sweep [CASE] --runs N`` flies Monte-Carlo variations of a case in
process on every CPU (noise seeds, start positions, gains: a CSV and a summary plot). ``--control-rate
HZ`` sets the companion's setpoint rate (physics and the flight controller stay at 1 kHz); lockstep
runs put both processes on one CPU (``--cpu``). ``ibvs-sitl batch [CASES...]`` runs cases in parallel and writes a
reproduction report (``<out>/reproduction.md``). ``ibvs-sitl soak [CASE]
--minutes N`` keeps both processes flying on the real-time clock and samples
their memory, descriptors, threads and CPU every 10 s (exit 1 if memory is not
flat within +-5 MB after the first minute). ``ibvs-sitl cases`` lists the
shipped cases; ``ibvs-sitl init DIR`` copies every shipped config into DIR to
edit.

Exit codes: 0 the run finished (converged or not: see the summary; with
``--fail-unconverged`` only if it converged), 1 a child process failed (its exit code and last log lines are printed), 2 bad
arguments or case file, 3 the run finished but its folder could not be written whole (a full or
read-only disk: the summary is printed, the missing files named), 4 the run finished and did not
converge, with ``--fail-unconverged`` (for CI), 130 interrupted by Ctrl-C or SIGTERM (every child is ended).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from ibvs_common import __version__
from ibvs_common.mavlink_url import check_url
from ibvs_common.tomlconfig import ConfigError
from ibvs_sitl.case import load_case, with_control_rate, with_output
from ibvs_sitl.closed_loop import simulate
from ibvs_sitl.metrics import summarize
from ibvs_sitl.orchestrator import ChildFailed, RunFolderIncomplete, SitlOptions, run_sitl, write_run_folder
from ibvs_sitl.progress import Progress
from ibvs_sitl.shipped import case_names, configs_dir, copy_configs, resolve_case

__all__ = ["main", "format_table"]

DEFAULT_CASE = "case1"


def format_table(summary: dict) -> str:
    """A two-column, human-readable table of a summary."""
    rows = []
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        elif isinstance(value, list):
            value = "; ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in value) or "none"
        rows.append((key, str(value)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _in_process(case_path: str, duration: float | None, out_root: Path, show: bool,
                control_rate_hz: float | None = None, output_mode: str | None = None,
                paper_conditions: bool = False, settings: tuple = ()) -> tuple[dict, Path]:
    case = load_case(case_path, settings)
    if paper_conditions:
        output_mode = "torque"
    if output_mode is not None:
        case = with_output(case, output_mode)
    if control_rate_hz is not None:
        case = with_control_rate(case, control_rate_hz)
    if duration is not None:
        case = dataclasses.replace(case, info=dataclasses.replace(case.info, duration_s=duration))
    bar = Progress(case.info.name, case.info.duration_s, show)
    started = time.perf_counter()

    def progress(sim_time_s: float) -> None:
        bar.update(sim_time_s, rtf=sim_time_s / max(time.perf_counter() - started, 1e-9))

    run = simulate(case, progress, paper_conditions=paper_conditions)
    bar.update(case.info.duration_s)
    bar.close()
    kind = "paper-conditions" if paper_conditions else "in-process"
    summary = summarize(run, case.info.name, time.perf_counter() - started, kind, case.controller_mode,
                        case.timing.setpoint_rate_hz)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    return summary, write_run_folder(case, run, summary, out_root / f"{case.info.name}-{kind}-{stamp}")


def _sitl(case_path: str, options: SitlOptions, out_root: Path, show: bool) -> tuple[dict, Path]:
    bar = Progress(Path(case_path).stem, options.duration_s or 1.0, show)
    try:
        return run_sitl(case_path, options, out_root, bar.update)
    finally:
        bar.close()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ibvs-sitl", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one case closed loop")
    run.add_argument("case", nargs="?", default=DEFAULT_CASE, help="a shipped case's name (see 'cases') or a case file (default: case1)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("--output-mode", choices=["rates", "torque"], help="setpoints: body rates or torque (default: the case's, rates)")
    run.add_argument("--duration", type=float, help="sim seconds after release (default: the case's)")
    run.add_argument("--realtime", action="store_true", help="wall-clock paced instead of lockstep (with --ardupilot-bin: ArduPilot at --speedup 1; with --px4-build: PX4 "
                          "paced at the wall clock; either way the companion talks to the flight stack directly)")
    run.add_argument("--control-rate", type=float, metavar="HZ",
                     help="the companion's setpoint rate (physics and the FC's rate loop stay at 1 kHz; default: the "
                          "case's, or 250 for body rates and 1000 for torque; 1000: the paper's 1 kHz)")
    run.add_argument("--cpu", type=int, metavar="N",
                     help="the CPU both lockstep processes run on (default: the last usable one; -1: no placement)")
    run.add_argument("--lockstep-timeout", type=float, metavar="S",
                     help="end the run (exit 1, the reason printed) when a lockstep step waits longer than S s (wall) "
                          "for its setpoint, instead of pacing by the wall clock until answers resume")
    run.add_argument("--zenoh-router", action="store_true", help="Zenoh star around a router instead of peer to peer")
    run.add_argument("--in-process", action="store_true", help="plant and controller in one process, no I/O")
    run.add_argument("--paper-conditions", action="store_true",
                     help="in process, as the paper simulates: torque at 1 kHz, the landmarks' ideal projections with no "
                          "field-of-view limit (docs/reproduction.md)")
    run.add_argument("--fail-unconverged", action="store_true",
                     help="exit 4 if the run did not converge (default: exit 0 whatever the summary says)")
    run.add_argument("--seed", type=int, help="the noise seed (default: the case's; a sweep's row gives its run's)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="settings",
                     help="set a case value, section.name=TOML value (e.g. controller.k_spring=20, "
                          "'start.position_m=[0.4,0.5,5.5]'; a number for a list sets every element); repeatable")
    run.add_argument("--out", default="runs", help="folder for run outputs (default: runs/)")
    run.add_argument("--flight-stack", choices=["px4", "ardupilot"], default="px4",
                     help="the flight stack the plant plays (ardupilot: ArduCopter's modes, GUIDED_NOGPS, streams on request)")
    run.add_argument("--ardupilot-bin", metavar="PATH",
                     help="with --flight-stack ardupilot: fly a real ArduCopter SITL binary (build/sitl/bin/arducopter), "
                          "the plant as its JSON physics backend; ArduPilot binds TCP ports on every interface, so the run "
                          "goes into a private network namespace where unshare can make one (docs/ardupilot.md)")
    run.add_argument("--ardupilot-truth-attitude", action="store_true", help="ArduPilot uses SITL's truth attitude, not EKF3")
    run.add_argument("--px4-build", metavar="DIR",
                     help="with --flight-stack px4: fly a real PX4 SITL build (PX4's build/px4_sitl_default), the plant "
                          "as its external simulator, in lockstep with PX4 and the companion (the companion's IMU and attitude "
                          "from the plant; --realtime: paced at the wall clock, on PX4's EKF2); PX4 binds UDP ports on every interface, so "
                          "the run goes into a private network namespace where unshare can make one (docs/px4.md)")
    run.add_argument("--host-network", action="store_true",
                     help="with --px4-build or --ardupilot-bin: stay in the host's network namespace (the flight stack's "
                          "ports on every interface)")
    run.add_argument("--gcs", action="append", metavar="URL", default=[],
                     help="give the plant a ground-station link, repeatable: e.g. udpout:127.0.0.1:14550 for "
                          "QGroundControl, or udpin:127.0.0.1:14551 for MAVProxy --master=udpout:127.0.0.1:14551")
    run.add_argument("--no-progress", action="store_true", help="hide the progress output")
    loud = run.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", action="store_true", help="no progress output (the summary is still printed)")
    loud.add_argument("-v", "--verbose", action="store_true", help="the two processes log at DEBUG (their logs are in the run folder)")
    batch = sub.add_parser("batch", help="run cases in parallel and write a reproduction report")
    batch.add_argument("cases", nargs="*", help="case names or files (default: the paper's Cases 1-7, case1-level, case1-clutter, case1-tags, case1-tags-level)")
    batch.add_argument("--jobs", type=int, default=2)
    batch.add_argument("--out", default="runs", help="folder for the runs (default: runs/)")
    batch.add_argument("--report", help="report file (default: <out>/reproduction.md)")
    batch.add_argument("--duration", type=float, help="sim seconds per run (default: each case's)")
    batch.add_argument("--control-rate", type=float, metavar="HZ", help="every run's setpoint rate (default: each case's)")
    rec = sub.add_parser("record", help="the recorder of a run across containers (docker/compose.yaml)")
    rec.add_argument("case", help="a shipped case's name or a case file")
    rec.add_argument("dir", help="the run folder")
    rec.add_argument("--duration", type=float, help="sim seconds after release (default: the case's)")
    rec.add_argument("--output-mode", choices=["rates", "torque"], help="setpoints: body rates or torque (default: the case's, rates)")
    rec.add_argument("--plant-host", default="plant", help="the plant's host name (default: plant)")
    rec.add_argument("--router-host", default="recorder", help="this container's host name (default: recorder)")
    rec.add_argument("--status-file", help="liveness file for a container HEALTHCHECK")
    rec.add_argument("--realtime", action="store_true", help="wall-clock paced instead of lockstep")
    soak = sub.add_parser("soak", help="both processes flying for minutes (real-time clock); memory, fds, threads, CPU every 10 s")
    soak.add_argument("case", nargs="?", default=DEFAULT_CASE, help="a shipped case's name or a case file (default: case1)")
    soak.add_argument("--minutes", type=float, default=10.0, help="how long (default 10)")
    soak.add_argument("--junk-hz", type=float, default=0.0, help="also send this many junk datagrams a second to the plant")
    soak.add_argument("--every", type=float, default=10.0, help="seconds between samples (default 10)")
    soak.add_argument("--out", default="runs", help="folder for the soak folder (default: runs/)")
    sub.add_parser("cases", help="list the shipped cases")
    sweep = sub.add_parser("sweep", help="a study: Monte-Carlo runs and grids of cases on every CPU or a Ray cluster; "
                                          "a table (CSV, Parquet) and a summary plot")
    sweep.add_argument("cases", nargs="*", help="shipped case names or case files (default: case6)")
    sweep.add_argument("--runs", type=int, help="seeds per grid point (default 100)")
    sweep.add_argument("--seed", type=int, help="run i of a grid point draws its noise and variations from seed + i (default 0)")
    sweep.add_argument("--start-jitter", type=float, metavar="M",
                       help="move each start by up to this much in world x and y (m, uniform; default 0)")
    sweep.add_argument("--gain-jitter", type=float, metavar="F",
                       help="scale the spring and damping gains by 1 +- F (uniform; default 0)")
    sweep.add_argument("--grid", action="append", metavar="KEY=V1,V2,...",
                       help="a grid axis over a case value (section.name, TOML values; e.g. controller.k_spring=50,100,200); "
                            "several: their Cartesian product; repeatable")
    sweep.add_argument("--set", action="append", dest="settings", metavar="KEY=VALUE",
                       help="set a case value on every run (e.g. case.duration_s=10); repeatable")
    sweep.add_argument("--sitl", action="store_true", help="two-process lockstep SITL flights instead of in-process ones")
    sweep.add_argument("--cluster", nargs="?", const="", metavar="ADDRESS",
                       help="run the flights as Ray tasks on an existing cluster: auto, HOST:PORT, ray://HOST:10001, or "
                            "none given: RAY_ADDRESS (needs pip install 'ibvs-companion[cluster]')")
    sweep.add_argument("--max-retries", type=int, default=3, help="with --cluster: retries of a flight whose worker dies (default 3)")
    sweep.add_argument("--resume", metavar="FOLDER", help="continue the study in FOLDER: fly only the runs its table lacks")
    sweep.add_argument("--jobs", type=int, dest="workers", help="local worker processes (default: one per usable CPU)")
    sweep.add_argument("--out", default="runs", help="folder for the sweep folder (default: runs/)")
    sweep.add_argument("--no-progress", action="store_true",
                       help="hide the progress output (exit status: 0, or 1 if a run failed: its row says why; 130 on Ctrl-C)")
    views = sub.add_parser("views", help="what the camera of each case sees from its start and goal, detections drawn (PNG)")
    views.add_argument("cases", nargs="*", default=["case1-tags", "case1-clutter"],
                       help="case names or files (default: case1-tags case1-clutter)")
    views.add_argument("--out", default="docs/images", help="folder for the PNG files (default: docs/images)")
    init = sub.add_parser("init", help="copy the shipped configs into a folder to edit")
    init.add_argument("dir", help="folder to create")
    return parser


def _study_spec(args):
    """The StudySpec the sweep's arguments ask for (None where not given: the default, or the resumed
    study's own); raises ConfigError or ValueError."""
    from ibvs_common.overrides import parse_setting, parse_values
    from ibvs_sitl.study import StudySpec

    asked = {"cases": tuple(args.cases) or None, "runs": args.runs, "seed": args.seed, "start_jitter_m": args.start_jitter,
             "gain_jitter": args.gain_jitter, "grid": tuple(parse_values(g) for g in args.grid) if args.grid else None,
             "settings": tuple(parse_setting(t) for t in args.settings) if args.settings else None,
             "sitl": args.sitl or None}
    asked = {k: v for k, v in asked.items() if v is not None}
    if args.resume:
        from ibvs_sitl.sweep import resume_spec

        spec = resume_spec(Path(args.resume))
        differ = [k for k, v in asked.items() if dataclasses.replace(spec, **{k: v}) != spec]
        if differ:
            raise ValueError(f"--resume {args.resume}: that study is {spec.to_json()}; this command changes "
                             f"{', '.join(sorted(differ))} (give none of them, or the same)")
        return spec
    return StudySpec(**asked)


def _sweep(args, parser) -> int:
    from ibvs_sitl.ray_cluster import ClusterUnavailable
    from ibvs_sitl.sweep import eta_text, new_study, run_study

    try:
        spec = _study_spec(args)
        for name in spec.cases:
            resolve_case(name)
    except (ConfigError, ValueError) as exc:
        parser.error(str(exc))
    if args.workers is not None and args.workers < 1:
        parser.error("--jobs must be >= 1")
    if args.max_retries < 0:
        parser.error("--max-retries must be >= 0")
    folder = Path(args.resume) if args.resume else new_study(spec, Path(args.out))
    bar = Progress(folder.name, spec.size, not args.no_progress, unit="runs")
    try:
        summary, folder = run_study(spec, folder, args.workers, args.cluster, args.max_retries,
                                    lambda done, failed, total, eta: bar.update(done, note=f"{failed} failed, {eta_text(eta)}"))
    except (ClusterUnavailable, ConfigError) as exc:
        print(f"ibvs-sitl: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ibvs-sitl: interrupted; the table keeps every run done ({folder}/results.csv); "
              f"ibvs-sitl sweep --resume {folder} flies the rest", file=sys.stderr)
        return 130
    finally:
        bar.close()
    print(format_table(summary))
    print(f"\nwrote {folder}/results.csv, results.parquet and summary.png")
    return 0 if not summary["failed"] else 1


def _settings(texts: list[str], seed: int | None) -> tuple:
    """``--set`` texts (and ``--seed``) as (key, value) settings; raises ConfigError."""
    from ibvs_common.overrides import parse_setting

    return tuple(parse_setting(t) for t in texts) + ((("case.seed", seed),) if seed is not None else ())


def _list_cases() -> int:
    names = case_names()
    width = max(map(len, names))
    for name in names:
        case = load_case(configs_dir() / "cases" / f"{name}.toml")
        print(f"{name:<{width}} {case.controller_mode:<6} {case.info.duration_s:>5.0f} s  {case.info.description}")
    return 0


def _init(dest: Path) -> int:
    written = copy_configs(dest)
    print(f"wrote {len(written)} files into {dest}/: edit them, then e.g. "
          f"ibvs-sitl run {dest / 'cases' / 'case1.toml'}")
    return 0


def _into_private_network(argv: list[str], ports: str) -> None:
    """Run this command again in a private network namespace (PX4 and ArduPilot bind every
    interface: ``ports`` says which of theirs), or say why the host's is used."""
    from ibvs_sitl.px4_sitl import PRIVATE_NETWORK_ENV, private_network_command

    if os.environ.get(PRIVATE_NETWORK_ENV):
        return
    command = private_network_command(argv)
    if command is None:
        print(f"ibvs-sitl: no private network namespace here (unshare -n refused): {ports} are open on every "
              "interface for this run", file=sys.stderr, flush=True)
        return
    os.environ[PRIVATE_NETWORK_ENV] = "1"
    os.execvp(command[0], command)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if getattr(args, "duration", None) is not None and not args.duration > 0:
        parser.error("--duration must be > 0")
    if getattr(args, "jobs", 1) < 1:
        parser.error("--jobs must be >= 1")
    for url in getattr(args, "gcs", []):
        try:
            check_url(url)
        except ValueError as exc:
            parser.error(f"--gcs: {exc}")
    if getattr(args, "ardupilot_bin", None):
        if args.flight_stack != "ardupilot":
            parser.error("--ardupilot-bin needs --flight-stack ardupilot")
        if not Path(args.ardupilot_bin).is_file():
            parser.error(f"--ardupilot-bin {args.ardupilot_bin}: no such file (an ArduCopter SITL binary, build/sitl/bin/arducopter)")
        if not args.host_network:
            _into_private_network(sys.argv[1:] if argv is None else argv, "ArduPilot's TCP ports")
    if getattr(args, "px4_build", None):
        from ibvs_sitl.px4_sitl import px4_binary

        if args.flight_stack != "px4":
            parser.error("--px4-build flies a real PX4: not with --flight-stack ardupilot")
        if px4_binary(Path(args.px4_build)) is None:
            parser.error(f"--px4-build {args.px4_build}: not a PX4 SITL build folder (no bin/px4 and etc/ in it; "
                         "build/px4_sitl_default after 'make px4_sitl_default', docs/px4.md)")
        if not args.host_network:
            _into_private_network(sys.argv[1:] if argv is None else argv, "PX4's UDP ports")
    # Ctrl-C and SIGTERM both end every child and exit 130, even when started with SIGINT ignored
    # (as a shell starts background jobs): the children run in sessions of their own
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    signal.signal(signal.SIGHUP, lambda signum, frame: print(
        "ibvs-sitl: SIGHUP ignored (the run goes on; Ctrl-C or SIGTERM stops it)", file=sys.stderr, flush=True))
    try:
        if args.command == "cases":
            return _list_cases()
        if args.command == "init":
            return _init(Path(args.dir))
        if args.command == "record":
            from ibvs_sitl.compose import record

            summary = record(resolve_case(args.case), Path(args.dir), args.duration, args.status_file,
                             args.plant_host, args.router_host, args.output_mode, args.realtime)
            print(format_table(summary))
            return 0
        if args.command == "soak":
            from ibvs_sitl.soak import soak

            if not (args.minutes > 0 and args.every > 0 and args.junk_hz >= 0):
                parser.error("--minutes and --every must be > 0, --junk-hz >= 0")
            result = soak(str(resolve_case(args.case)), args.minutes, Path(args.out), args.junk_hz, args.every)
            folder = result.pop("folder")
            print(format_table({k: json.dumps(v) if isinstance(v, dict) else v for k, v in result.items()}))
            print(f"\nwrote {folder}/")
            return 0 if result["flat"] else 1
        if args.command == "sweep":
            return _sweep(args, parser)
        if args.command == "views":
            from ibvs_sitl.camera_views import camera_views

            for name in args.cases:
                for path in camera_views(load_case(resolve_case(name)), Path(args.out)):
                    print(f"wrote {path}")
            return 0
        if args.command == "batch":
            from ibvs_sitl.batch import run_batch

            out = Path(args.out)
            report = Path(args.report) if args.report else out / "reproduction.md"
            return run_batch([str(resolve_case(c)) for c in args.cases], args.jobs, out, report, args.duration,
                             args.control_rate)
        show = not (args.no_progress or args.quiet or args.json)
        case_path = str(resolve_case(args.case))
        settings = _settings(args.settings, args.seed)
        load_case(case_path, settings)
        if args.paper_conditions and args.output_mode == "rates":
            parser.error("--paper-conditions flies torque at 1 kHz, not --output-mode rates")
        if args.in_process or args.paper_conditions:
            summary, folder = _in_process(case_path, args.duration, Path(args.out), show, args.control_rate, args.output_mode,
                                          args.paper_conditions, settings)
        else:
            options = SitlOptions(output_mode=args.output_mode, duration_s=args.duration, realtime=args.realtime,
                                  zenoh_router=args.zenoh_router, gcs_urls=tuple(args.gcs),
                                  log_level="DEBUG" if args.verbose else "INFO", flight_stack=args.flight_stack,
                                  ardupilot_bin=Path(args.ardupilot_bin) if args.ardupilot_bin else None,
                                  ardupilot_truth_attitude=args.ardupilot_truth_attitude,
                                  px4_build=Path(args.px4_build) if args.px4_build else None, control_rate_hz=args.control_rate,
                                  cpu=args.cpu, lockstep_timeout_s=args.lockstep_timeout, settings=settings)
            summary, folder = _sitl(case_path, options, Path(args.out), show)
    except ConfigError as exc:
        print(f"ibvs-sitl: {exc}", file=sys.stderr)
        return 2
    except ChildFailed as exc:
        print(f"ibvs-sitl: {exc}", file=sys.stderr)
        return 1
    except RunFolderIncomplete as exc:  # the flight is done; its summary is not lost with the files
        print(json.dumps({**exc.summary, "run_folder": str(exc.folder)}) if args.json else format_table(exc.summary))
        print(f"ibvs-sitl: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("ibvs-sitl: interrupted; every child process was ended", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps({**summary, "run_folder": str(folder.resolve())}))
    else:
        print(format_table(summary))
        print(f"\nwrote {folder}/")
    if args.fail_unconverged and not summary["converged"]:
        print(f"ibvs-sitl: {summary['case']} did not converge (final error {summary['final_position_error_m']:.3f} m); "
              "exit 4 (--fail-unconverged)", file=sys.stderr)
        return 4
    return 0


if __name__ == "__main__":
    sys.exit(main())
