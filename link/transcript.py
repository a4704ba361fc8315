"""The modem transcript: every byte a split-link side wrote to its modem and read from it, time-stamped.

Theory of operation
-------------------
Goby3's modem drivers make every raw byte visible (``driver_base.h``); so does
this. A split-link side (:mod:`link.split`) hands each chunk it writes to the
serial port (``tx``: towards the modem, and so the water) and each chunk the
port gives it (``rx``: from the modem) to a :class:`Transcript`, with the
mission time it passed and the wall time (UTC). One JSON object a line, so
``jq`` and ``grep`` read it::

    {"t_s": 12.345678, "utc": "2026-12-20T15:00:00.123456Z", "side": "vehicle",
     "dir": "tx", "n": 24, "hex": "2443434359432c..."}

Bounded: when the file passes ``max_bytes`` it becomes ``<name>.1`` (the one
before is dropped) and a new file starts, so at most about twice ``max_bytes``
stay on disk; ``rotations`` counts it. A write that fails is counted
(``errors``) and logged once -- the link carries on without its transcript.
A ``sink`` (the side's mission recorder, :class:`shared.record.MissionRecorder`'s
``json``) gets every record too, so the MCAP record carries the transcript as
a channel ``/link-<side>/modem``.

:func:`read_transcript` reads one back (a torn last line, from a kill -9, or
any line that is not a record is skipped and counted, never raised);
:func:`render` prints a record for a person: time, direction arrow, byte
count, and the bytes as text with non-printables escaped (the Micro-Modem's
NMEA and Iridium's AT commands are text) or as hex.
"""

from __future__ import annotations

import json
import logging
import threading
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

log = logging.getLogger("corobot.link.transcript")

DIRECTIONS = ("tx", "rx")  # tx: written to the modem (towards the water); rx: read from the modem
DEFAULT_MAX_BYTES = 8 * 1024 * 1024
FILE_NAME = "modem-transcript.jsonl"


def _utc(wall: datetime) -> str:
    return wall.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def record(side: str, direction: str, data: bytes, t_s: float, wall: datetime) -> dict[str, Any]:
    """One transcript record (module docstring)."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    return {
        "t_s": round(float(t_s), 6),
        "utc": _utc(wall),
        "side": side,
        "dir": direction,
        "n": len(data),
        "hex": bytes(data).hex(),
    }


class Transcript:
    """Appends every modem byte of one side to ``path`` (module docstring). Thread-safe."""

    def __init__(
        self,
        path: str | Path,
        side: str,
        *,
        max_bytes: int = DEFAULT_MAX_BYTES,
        sink: Callable[[str, dict], Any] | None = None,
    ) -> None:
        if max_bytes < 1024:
            raise ValueError(f"max_bytes must be at least 1024, got {max_bytes}")
        self.path = Path(path)
        self.side = side
        self.max_bytes = int(max_bytes)
        self.sink = sink
        self.counters = {"records": 0, "tx_bytes": 0, "rx_bytes": 0, "rotations": 0, "errors": 0}
        self._lock = threading.Lock()
        self._file: Any = None
        self._size = 0

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("a", encoding="ascii")
        self._size = self._file.tell()

    def _rotate(self) -> None:
        self._file.close()
        self.path.replace(self.path.with_name(self.path.name + ".1"))
        self.counters["rotations"] += 1
        self._open()

    def add(self, direction: str, data: bytes, t_s: float, wall: datetime | None = None) -> None:
        """Record ``data`` passing in ``direction`` at mission time ``t_s`` (wall time ``wall``, default now)."""
        if not data:
            return
        rec = record(self.side, direction, data, t_s, wall or datetime.now(timezone.utc))
        line = json.dumps(rec, separators=(",", ":")) + "\n"
        with self._lock:
            self.counters["records"] += 1
            self.counters[f"{direction}_bytes"] += len(data)
            try:
                if self._file is None:
                    self._open()
                elif self._size + len(line) > self.max_bytes and self._size > 0:
                    self._rotate()
                self._file.write(line)
                self._file.flush()  # a kill -9 loses nothing already written
                self._size += len(line)
            except (OSError, ValueError) as exc:
                self.counters["errors"] += 1
                if self.counters["errors"] == 1:
                    log.warning(
                        "cannot write the modem transcript %s: %s (further errors only counted)", self.path, exc
                    )
            if self.sink is not None:  # under the lock: the record keeps the file's order (a non-blocking put)
                try:
                    self.sink("modem", rec)
                except Exception:  # noqa: BLE001 - the record is best effort; the link is not
                    self.counters["errors"] += 1

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                try:
                    self._file.close()
                except OSError:
                    pass
                self._file = None


def read_transcript(path: str | Path, bad: list | None = None) -> Iterator[dict[str, Any]]:
    """The records of a transcript file, in order, each with ``data`` (the bytes); lines that are not
    records are skipped (appended to ``bad`` as (line number, reason) if given)."""
    with Path(path).open("r", encoding="ascii", errors="replace") as f:
        for i, line in enumerate(f, 1):
            try:
                rec = json.loads(line)
                if not isinstance(rec, dict) or rec.get("dir") not in DIRECTIONS:
                    raise ValueError("not a transcript record")
                data = bytes.fromhex(rec["hex"])
                if rec.get("n") != len(data):
                    raise ValueError(f"n={rec.get('n')} but {len(data)} bytes")
                float(rec["t_s"])
            except (ValueError, KeyError, TypeError) as exc:
                if bad is not None:
                    bad.append((i, str(exc)))
                continue
            rec["data"] = data
            yield rec


def _text(data: bytes) -> str:
    out = []
    for b in data:
        c = chr(b)
        if c == "\\":
            out.append("\\\\")
        elif 32 <= b < 127:
            out.append(c)
        else:
            out.append({10: "\\n", 13: "\\r", 9: "\\t"}.get(b, f"\\x{b:02x}"))
    return "".join(out)


def render(rec: dict[str, Any], *, hex_dump: bool = False) -> str:
    """One line for a person: mission time, UTC, side, arrow (``>`` to the modem, ``<`` from it), bytes."""
    arrow = ">" if rec["dir"] == "tx" else "<"
    data = rec["data"] if "data" in rec else bytes.fromhex(rec["hex"])
    body = data.hex(" ") if hex_dump else _text(data)
    return f"{float(rec['t_s']):12.3f} s  {rec['utc']}  {rec['side']} {arrow} {len(data):4d} B  {body}"
