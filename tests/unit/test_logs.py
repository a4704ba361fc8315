"""shared/logs.py: log files 0600, console-only records kept out of files, and a log that cannot be written
(a full disk: /dev/full) costs one line on stderr, never logging's "--- Logging error ---" traceback."""

from __future__ import annotations

import logging
import stat

from corobot.shared.logs import file_handler


def test_a_log_file_is_private_and_gets_no_console_only_record(tmp_path):
    path = tmp_path / "x.log"
    path.write_text("")
    path.chmod(0o644)  # an older log, made before: made private too
    handler = file_handler(path)
    log = logging.getLogger("test.logs.private")
    log.addHandler(handler)
    try:
        log.warning("open http://127.0.0.1:1/?token=%s", "s3cret-token-value", extra={"console_only": True})
        log.warning("an ordinary line")
    finally:
        log.removeHandler(handler)
        handler.close()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert "an ordinary line" in text and "s3cret" not in text


def test_a_full_disk_is_one_line_naming_the_file_not_a_traceback(capfd):
    handler = file_handler("/dev/full")  # every write: ENOSPC
    log = logging.getLogger("test.logs.full")
    log.addHandler(handler)
    log.propagate = False
    try:
        for i in range(20):
            log.warning("line %d", i)
    finally:
        log.removeHandler(handler)
        try:
            handler.close()
        except OSError:
            pass
    err = capfd.readouterr().err
    assert "Logging error" not in err and "Traceback" not in err, err
    assert err.strip().splitlines() == [
        "cannot write the log to /dev/full: No space left on device (1 lines lost so far)"
    ], err


def test_the_mission_record_gets_no_console_only_record():
    from corobot.shared.record import RecordLogHandler

    class FakeRecorder:
        def __init__(self):
            self.lines = []

        def log_record(self, level, name, text):
            self.lines.append(text)

    rec = FakeRecorder()
    handler = RecordLogHandler(rec)
    log = logging.getLogger("test.logs.record")
    log.addHandler(handler)
    log.propagate = False
    try:
        log.warning("open http://127.0.0.1:1/?token=%s", "s3cret-token-value", extra={"console_only": True})
        log.warning("an ordinary line")
    finally:
        log.removeHandler(handler)
    assert rec.lines == ["an ordinary line"]
