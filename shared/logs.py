"""One logging set-up for every corobot command: the same format on the console and in log files.

``setup_logging(level, log_file)`` replaces the root logger's handlers (so
calling it twice, as tests that run several commands in one process do, does
not double every line) with one console handler on stderr and, if given, one
UTF-8 file handler. Lines look like::

    2026-01-02 10:11:12,345 INFO corobot.vehicle: mission running: started

which ``grep``, ``lnav`` and log shippers read as they are.

Log files are created mode 0600 (a log may name keys' ids, hosts, what was
refused); a record logged with ``extra={"console_only": True}`` (the console's
login link, which carries its token) reaches the console but never a file.
A handler that cannot write (a full disk, a closed stderr) says so once a
minute in one line naming the file, never with logging's
"--- Logging error ---" traceback, and the process goes on.
"""

from __future__ import annotations

import logging
import os
import stat
import sys
import time
from pathlib import Path

from corobot.shared.errors import CorobotError

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def formatter() -> logging.Formatter:
    return logging.Formatter(FORMAT)


def add_log_level_argument(parser, default: str = "INFO") -> None:
    """The ``--log-level`` flag every long-running command has."""
    parser.add_argument("--log-level", default=default, choices=LEVELS, help="log level")


def _not_console_only(record: logging.LogRecord) -> bool:
    return not getattr(record, "console_only", False)


class _QuietErrors:
    """handleError without the traceback: one line on stderr per minute, naming the handler's file."""

    failures = 0
    _said_s = -float("inf")

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        self.failures += 1
        exc = sys.exc_info()[1]
        now = time.monotonic()
        if now - self._said_s < 60.0:
            return
        self._said_s = now
        where = getattr(self, "baseFilename", None) or "the console"
        stderr = sys.__stderr__
        if stderr is None:  # started without a stderr at all: nowhere to say it
            return
        try:
            stderr.write(
                f"cannot write the log to {where}: {getattr(exc, 'strerror', None) or exc} "
                f"({self.failures} lines lost so far)\n"
            )
            stderr.flush()
        except (OSError, ValueError, AttributeError):
            pass


class PrivateFileHandler(_QuietErrors, logging.FileHandler):
    """A FileHandler whose file is created mode 0600 (and made so if it already existed)."""

    def _open(self):
        fd = os.open(self.baseFilename, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        try:
            if stat.S_ISREG(os.fstat(fd).st_mode):  # never a device's mode (a log to /dev/null)
                os.fchmod(fd, 0o600)
        except OSError:
            pass
        return os.fdopen(fd, "a", encoding=self.encoding, errors=self.errors)


class ConsoleHandler(_QuietErrors, logging.StreamHandler):
    pass


def file_handler(path: str | Path) -> logging.FileHandler:
    """A UTF-8 file handler (mode 0600) in the shared format, leaving out console-only records; CorobotError
    naming ``path`` if it cannot be opened."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = PrivateFileHandler(path, encoding="utf-8")
        handler.addFilter(_not_console_only)
    except OSError as exc:
        raise CorobotError(f"cannot write the log file {path}: {exc.strerror or exc}") from None
    handler.setFormatter(formatter())
    return handler


def setup_logging(level: str | int = "INFO", log_file: str | Path | None = None) -> None:
    """Root logger at ``level`` to stderr (and ``log_file``, appended), in :data:`FORMAT`."""
    handlers: list[logging.Handler] = [ConsoleHandler(sys.stderr)]
    if log_file is not None:
        handlers.append(file_handler(log_file))
    for h in handlers:
        h.setFormatter(formatter())
    logging.basicConfig(
        level=getattr(logging, level) if isinstance(level, str) else level, handlers=handlers, force=True
    )
