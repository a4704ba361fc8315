"""Append-only JSON-lines files: the one on-disk format every process writes what it must not lose in.

Why this is in ``shared/``: the design keeps file I/O out of ``shared/``, but
this is the one on-disk format that the vehicle (``vehicle/store.py``), the
station (``topside/store.py``) and the study (``sim/study/experiment.py``) must agree
on, and ``vehicle`` and ``topside`` may not import each other. So the format and
its crash rules live here once, in pure standard library, instead of in three
copies that drift (they did: one reader skipped a torn tail without cutting it,
and the next append was glued onto the fragment and lost).

Theory of operation
-------------------
A file is a sequence of lines, each one JSON object followed by ``\\n``. A
writer appends whole lines -- one ``write`` per record, or per batch of records
that belong together -- then flushes and (by default) ``fsync``-s, so a crash
loses at most the write in progress, which leaves a *torn tail*: a last line
that is not a JSON object: cut short (no newline), or a complete line of
garbage (the zeros a power cut can leave at the end of a file). A last line
that *is* a whole JSON object and lacks only its newline is not torn (no
prefix of a JSON object parses; a text editor may drop the final newline): it
is kept, and the appender writes the missing newline before appending.

* :func:`read` / :func:`scan` never change the file. They return every line
  that is a JSON object; a torn last line is skipped and reported
  (``Scan.torn_bytes``); a bad line in the middle (not the writer's doing: an
  edit, a disk error) is skipped, counted and logged, and left in place.
* :class:`Appender` cuts a torn tail off the file (truncate to the end of the
  last complete line) before its first append, so the next record starts on a
  fresh line instead of being glued onto the fragment. After that it only
  appends.

Invariants: one writer per file at a time (the process that owns it); a line
is on disk whole or, if it is the last one, reported torn and never both read
and cut; :func:`read` of a file an :class:`Appender` repaired returns what it
returned before the repair, then every record appended since, in order.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

__all__ = ["Scan", "scan", "read", "repair", "Appender", "append", "dumps"]

log = logging.getLogger(__name__)


def dumps(record: dict[str, Any], *, allow_nan: bool = True, compact: bool = False) -> str:
    """One record as one line (with its ``\\n``); ValueError if it is not a dict (or, unless
    ``allow_nan``, holds NaN/inf, which Python reads back but strict JSON readers refuse).
    ``compact`` drops the spaces after ``,`` and ``:`` (the same JSON, fewer bytes)."""
    if not isinstance(record, dict):
        raise ValueError(f"a JSON-lines record must be a dict, got {type(record).__name__}")
    return json.dumps(record, separators=(",", ":") if compact else None, allow_nan=allow_nan) + "\n"


@dataclass
class Scan:
    """What :func:`scan` found in a file."""

    records: list[dict[str, Any]] = field(default_factory=list)
    bad_lines: list[int] = field(default_factory=list)  # 1-based numbers of bad complete lines, skipped
    torn_bytes: int = 0  # length of a torn last line (0: none)
    good_bytes: int = 0  # where the last complete, valid line ends
    unterminated: bool = False  # the last line is a whole record without "\n"

    @property
    def torn(self) -> bool:
        return self.torn_bytes > 0


def _parse(line: bytes) -> dict[str, Any] | None:
    try:
        obj = json.loads(line)
    except (ValueError, UnicodeDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


def scan(path: str | Path) -> Scan:
    """Every JSON object in ``path`` (missing file: none), with what was skipped; never writes."""
    path = Path(path)
    out = Scan()
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return out
    lines = raw.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline, else the unterminated last line
    # a complete last line that is not JSON is torn too (a write cut short, then a newline from nowhere,
    # or a power cut's zeros): it is cut like an unterminated one, not kept as a "bad middle line"
    while lines and not lines[-1].strip() and not tail:
        lines.pop()  # trailing blank lines are harmless; look at the last real one
    last_bad = bool(lines) and not tail and _parse(lines[-1]) is None
    offset = 0
    for n, line in enumerate(lines, 1):
        end = offset + len(line) + 1
        if n == len(lines) and last_bad:
            out.torn_bytes = len(raw) - offset
            break
        if line.strip():
            obj = _parse(line)
            if obj is None:
                out.bad_lines.append(n)
                log.warning("%s line %d is not a JSON object; skipped", path, n)
            else:
                out.records.append(obj)
        out.good_bytes = end
        offset = end
    if tail:
        obj = _parse(tail)
        if obj is not None:
            # only its newline is missing: a prefix of a JSON object never parses, so this is the whole
            # record (or a hand edit); kept, and the appender adds the newline before appending
            out.records.append(obj)
            out.unterminated = True
            out.good_bytes = len(raw)
        else:
            out.torn_bytes = len(raw) - out.good_bytes
    if out.torn_bytes:
        log.warning("%s: last line torn (%d bytes, a write cut short); skipped", path, out.torn_bytes)
    return out


def read(path: str | Path) -> list[dict[str, Any]]:
    """Every complete record in ``path`` (``[]`` if it does not exist); a torn last line is skipped and logged."""
    return scan(path).records


def repair(path: str | Path) -> int:
    """Cut a torn tail off ``path`` (the writer does this before appending); returns the bytes cut."""
    path = Path(path)
    found = scan(path)
    if found.torn_bytes:
        with open(path, "r+b") as f:
            f.truncate(found.good_bytes)
            f.flush()
            os.fsync(f.fileno())
        log.warning("%s: cut off a torn last line (%d bytes) before appending", path, found.torn_bytes)
    elif found.unterminated:
        with open(path, "ab") as f:  # complete it, so the next record starts on its own line
            f.write(b"\n")
            f.flush()
            os.fsync(f.fileno())
    return found.torn_bytes


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class Appender:
    """Appends whole lines to one JSON-lines file, after cutting off a torn tail.

    ``sync=True`` fsyncs after every append (what a crash must not lose);
    ``sync=False`` only flushes, and :meth:`sync` / :meth:`close` fsync.
    The file (and its folder) is created on :meth:`open`, which the first
    append calls. ``cut_bytes`` says how much torn tail the opening removed.
    """

    def __init__(self, path: str | Path, *, sync: bool = True, allow_nan: bool = True, compact: bool = False) -> None:
        self.path = Path(path)
        self.fsync_each = sync
        self.allow_nan = allow_nan
        self.compact = compact
        self.cut_bytes = 0
        self._file: IO[str] | None = None

    def open(self) -> Appender:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            created = not self.path.exists()
            self.cut_bytes = repair(self.path)
            self._file = open(self.path, "a", encoding="utf-8", newline="\n")
            if created:
                _fsync_dir(self.path.parent)  # the new file's name survives a power cut too
        return self

    def append(self, record: dict[str, Any]) -> None:
        """One record, one line, one write."""
        self.append_many((record,))

    def append_many(self, records: Iterable[dict[str, Any]]) -> None:
        """Records that belong together in ONE write (a crash leaves a prefix of them, then a torn line)."""
        text = "".join(
            dumps(r, allow_nan=self.allow_nan, compact=self.compact) for r in records
        )  # every record is encoded before anything is written
        if not text:
            return
        f = self.open()._file
        assert f is not None
        f.write(text)
        f.flush()
        if self.fsync_each:
            os.fsync(f.fileno())

    def sync(self) -> None:
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())

    def close(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                f.flush()
                os.fsync(f.fileno())
            finally:
                f.close()

    def __enter__(self) -> Appender:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


def append(path: str | Path, record: dict[str, Any]) -> None:
    """Append one record to ``path`` (open, cut a torn tail, write, flush, fsync, close)."""
    with Appender(path) as a:
        a.append(record)
