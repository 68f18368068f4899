"""The three commands' manners, each as a real process: exit 2 and a reason (never a traceback) for a
bad flag or value, one logfmt format read by a logfmt parser nobody here wrote, journald priorities,
-v/-q, SIGHUP logged and survived, whole progress lines off a terminal."""

import io
import os
import signal
import subprocess
import sys
import time
from datetime import datetime

import logfmt
import pytest

from ibvs_sitl import progress
from tests.processes import free_port, free_tcp_port, gcs_link, hello, plant_args, running, wait_for

pytestmark = pytest.mark.process

PLANT = [sys.executable, "-m", "sitl_plant.server"]
COMPANION = [sys.executable, "-m", "companion.daemon"]
SITL = [sys.executable, "-m", "ibvs_sitl.cli"]


@pytest.mark.parametrize("command, args, says", [
    (PLANT, ["--log-level", "LOUD"], "invalid choice: 'LOUD'"),
    (PLANT, ["--mavlink", "udpout:localhost:abc", "--duration", "1"], "port 'abc' is not a number"),
    (PLANT, ["--gcs", "qgc", "--duration", "1"], "MAVLink URL 'qgc'"),
    (PLANT, ["--clock", "fast"], "invalid choice: 'fast'"),
    (PLANT, ["--duration", "soon"], "invalid float value"),
    (COMPANION, ["--log-level", "LOUD"], "invalid choice: 'LOUD'"),
    (COMPANION, ["--mavlink", "udpout:127.0.0.1"], "expected udpout:HOST:PORT"),
    (COMPANION, ["--output-mode", "thrust"], "invalid choice: 'thrust'"),
    (COMPANION, ["-v", "-q"], "not allowed with argument"),
    (SITL, ["run", "--duration", "-1"], "--duration must be > 0"),
    (SITL, ["run", "--gcs", "udpin:127.0.0.1:99999"], "port '99999' is not a number in 1-65535"),
    (SITL, ["batch", "--jobs", "0"], "--jobs must be >= 1"),
    (SITL, ["run", "--no-such-flag"], "unrecognized arguments"),
    (SITL, ["run", "no-such-case"], "no-such-case"),
])
def test_a_bad_flag_or_value_exits_2_with_the_reason_and_no_traceback(command, args, says):
    proc = subprocess.run([*command, *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def _logfmt_lines(text: str) -> list[dict]:
    lines = [line for line in text.splitlines() if line.strip()]
    parsed = [next(iter(logfmt.parse(io.StringIO(line + "\n")))) for line in lines]
    for line, fields in zip(lines, parsed):
        assert {"ts", "level", "logger"} <= set(fields) and ("event" in fields or "msg" in fields), line
        datetime.fromisoformat(fields["ts"])
    return parsed


def test_both_daemons_write_one_logfmt_format_with_quoted_values():
    with running(plant_args(free_port(), free_tcp_port(), "--duration", "0.5")) as plant:
        plant.popen.wait(timeout=60)
    with running([*COMPANION, "--mavlink", f"udpin:127.0.0.1:{free_port()}", "--zenoh-connect", f"tcp/127.0.0.1:{free_tcp_port()}"]) as companion:
        time.sleep(2.0)
    for text in (plant.output(), companion.output()):
        fields = _logfmt_lines(text)
        assert len(fields) >= 2
    up = next(f for f in _logfmt_lines(plant.output()) if f.get("msg", "").startswith("sitl-plant up"))
    assert "clock=realtime" in up["msg"]  # a message with spaces and '=' is one quoted value


def test_under_systemd_each_line_starts_with_its_journald_priority():
    proc = subprocess.run([*plant_args(free_port(), free_tcp_port(), "--duration", "0.3")], capture_output=True, text=True,
                          timeout=60, env={**os.environ, "JOURNAL_STREAM": "8:12345"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines and all(line.startswith("<6>ts=") or line.startswith("<4>ts=") for line in lines), lines


def test_quiet_logs_warnings_only_and_verbose_logs_debug():
    quiet = subprocess.run([*plant_args(free_port(), free_tcp_port(), "--duration", "0.3", "-q")], capture_output=True, text=True, timeout=60)
    assert quiet.returncode == 0 and "level=INFO" not in quiet.stderr, quiet.stderr
    port = free_port()
    with running(plant_args(port, free_tcp_port(), "-v")) as plant:
        link = gcs_link(port)
        hello(link)
        link.mav.command_long_send(1, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0)
        wait_for(link, "COMMAND_ACK", 5.0)
        link.close()
        time.sleep(0.3)
    assert "level=DEBUG" in plant.output() and "event=command command=512" in plant.output()


@pytest.mark.parametrize("daemon", ["plant", "companion"])
def test_sighup_is_logged_and_survived_then_sigterm_stops_cleanly(daemon):
    if daemon == "plant":
        args = plant_args(free_port(), free_tcp_port())
    else:
        args = [*COMPANION, "--mavlink", f"udpin:127.0.0.1:{free_port()}", "--zenoh-connect", f"tcp/127.0.0.1:{free_tcp_port()}"]
    with running(args) as proc:
        time.sleep(2.0)
        proc.popen.send_signal(signal.SIGHUP)
        time.sleep(1.0)
        assert proc.popen.poll() is None, proc.output()  # still running
        proc.popen.send_signal(signal.SIGTERM)
        assert proc.popen.wait(timeout=15) == 0
    assert "event=sighup action=ignored" in proc.output()


def test_progress_off_a_terminal_is_one_whole_line_every_few_seconds(monkeypatch):
    stream = io.StringIO()  # not a TTY, as a log file or a CI console
    monkeypatch.setattr(progress, "LINE_EVERY_S", 0.0)
    bar = progress.Progress("case1", 30.0, stream=stream)
    for sim_s in (1.0, 2.0, 3.0):
        bar.update(sim_s, rtf=1.25)
    bar.close()
    lines = stream.getvalue().split("\n")
    assert "\r" not in stream.getvalue()
    assert lines[:3] == [f"progress: case1 {s:.1f}/30 sim s ({s / 30 * 100:.0f}%), 1.25x real time" for s in (1.0, 2.0, 3.0)]


def test_a_run_on_a_full_disk_prints_its_summary_names_what_is_missing_and_exits_3(tmp_path):
    from tests.ibvs_common.tmpfs import fill, small_tmpfs

    with small_tmpfs(tmp_path / "disk", "256k") as disk:
        fill(disk)
        done = subprocess.run([*SITL, "run", "case1", "--in-process", "--duration", "2", "--no-progress", "--out", str(disk)],
                              capture_output=True, text=True, timeout=300)
    assert done.returncode == 3, done.stderr
    assert "converged" in done.stdout and "incomplete" in done.stderr and "No space left" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_read_only_out_folder_is_refused_before_the_run_with_exit_2(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    if os.geteuid() == 0:  # root writes anywhere: a read-only mount stands in
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(out)], capture_output=True)
        if done.returncode:
            pytest.skip("cannot mount a read-only tmpfs here")
    try:
        done = subprocess.run([*SITL, "run", "case1", "--duration", "1", "--no-progress", "--out", str(out)],
                              capture_output=True, text=True, timeout=120)
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(out)], capture_output=True)
    assert done.returncode == 2 and "cannot write the run folder" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("text", ['name = "../../../x"\n', "[start]\nposition_m = [0.0, 0.0, -1.0]\n", "[controller]\nk_spring = [1e308, 1e308, 1e308]\n"])
def test_a_bad_case_value_is_exit_2_naming_its_table_not_a_traceback_or_a_folder_outside_out(tmp_path, text):
    from tests.conftest import CASES

    case = tmp_path / "bad.toml"
    case.write_text(f'[case]\nbase = "{CASES / "case1.toml"}"\n' + text)
    done = subprocess.run([*SITL, "run", str(case), "--in-process", "--no-progress", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr and "[" in done.stderr, done.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
