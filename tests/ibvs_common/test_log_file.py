"""Side files on a full disk: the tlog, the log file and the status file pause, count and resume,
and never raise; on a real tmpfs filled to the last byte, and on /dev/full."""

import logging


from ibvs_common.health import StatusFile
from ibvs_common.log_file import LogFile, LogFileHandler
from ibvs_common.mavlink_io import Tlog, mavutil
from tests.ibvs_common.tmpfs import fill, small_tmpfs

RECORD = b"r" * 100


def test_a_full_disk_pauses_the_file_with_one_warning_keeps_records_whole_and_resumes_when_space_returns(tmp_path):
    warnings = []
    with small_tmpfs(tmp_path / "disk") as disk:
        log = LogFile(disk / "run.tlog", warn=warnings.append, flush_bytes=1000, flush_s=60.0)
        filler = fill(disk)
        for _ in range(200):
            log.write(RECORD)  # never raises
        assert log.paused and log.dropped >= 190 and len(warnings) == 1 and "logging paused" in warnings[0]
        assert (disk / "run.tlog").stat().st_size % len(RECORD) == 0  # no half record
        filler.unlink()
        log._retry_at = 0.0  # the next retry is due (it comes every RETRY_S)
        for _ in range(20):
            log.write(RECORD)
        log.close()
        assert not log.paused and len(warnings) == 2 and "writing again" in warnings[1]
        size = (disk / "run.tlog").stat().st_size
    assert size % len(RECORD) == 0 and size >= 10 * len(RECORD)


def test_the_tlog_on_a_full_device_never_fails_a_send():
    tlog = Tlog("/dev/full")
    sender = mavutil.mavlink_connection("udpout:127.0.0.1:9", source_system=1)
    tlog.attach(sender)
    for _ in range(2000):
        sender.mav.heartbeat_send(18, 8, 0, 0, 4)  # each send ends in the tlog's callback
    tlog.close()
    sender.close()
    assert tlog.file.dropped == 2000 and tlog.file.written == 0


def test_the_log_file_handler_and_the_status_file_on_a_full_disk_go_quiet_not_down(tmp_path, capsys):
    with small_tmpfs(tmp_path / "disk", "64k") as disk:
        handler = LogFileHandler(disk / "daemon.log")
        logger = logging.getLogger("test_full_disk")
        logger.addHandler(handler)
        status = StatusFile(disk / "status.json", "test", period_s=0.0)
        fill(disk)
        for k in range(100):
            logger.warning("line %d", k)
            status.update(k=k)
        logger.removeHandler(handler)
        handler.close()
    err = capsys.readouterr().err
    assert err.count("logging paused") == 1 and err.count("status not written") == 1
    assert "Traceback" not in err and "Logging error" not in err
    assert handler.file.dropped >= 90 and status.failures == 100
