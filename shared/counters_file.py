"""Every process's counters as one file, ``<data folder>/counters.json``, that adds up across restarts.

Theory of operation
-------------------
A process (vehicle, topside station, link relay or split side, simulator,
camera) keeps its tallies in memory as it runs: what it did (``counters``),
what it refused to believe (``refused``: authentication, camera images, ...)
and what it threw away (``dropped``: inbox overflow, malformed payloads, ...).
:class:`CountersFile` writes them, every stats period and at shutdown, as one
JSON object with a stable schema (docs/processes.md)::

    {"schema": 1, "process": "vehicle", "mission": "m1", "stamp_s": 123.4,
     "wall_utc": "2026-...Z", "restarts": 1,
     "counters": {...}, "refused": {...}, "dropped": {...}, "extra": {...}}

``stamp_s`` is mission time (the process's clock), ``wall_utc`` only a hint
for a person. Restarts: at construction the file is read; if it is this
process's and this mission's, its three count sections become the *base*, and
every later save writes base + this run's counts, so a killed and restarted
process reports the whole mission. Numbers add up, nested dicts add up key by
key, a key only one side has is kept; ``extra`` (settings, resume state) is
the current run's alone. A file that is missing, unreadable, of another
process or mission starts the base at zero (logged), never a crash.

Writes are atomic (:func:`shared.clock.save_json_atomic`): a reader, such as
the rehearsal report or the fault matrix (tests/harness/faults.py), sees the
old file or the new one. Readers use :func:`read_counters`, which returns
None for anything that is not such a file.

Pure apart from the two file operations; time comes from the caller.
"""

from __future__ import annotations

import logging
import math
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping

from corobot.shared.clock import load_json_state, save_json_atomic

log = logging.getLogger("corobot.counters")

SCHEMA = 1
FILE_NAME = "counters.json"
SECTIONS = ("counters", "refused", "dropped")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def add_counts(base: Mapping[str, Any], current: Mapping[str, Any]) -> dict[str, Any]:
    """``current`` with every number of ``base`` added (recursively by key); keys of one side only are kept."""
    out: dict[str, Any] = dict(current)
    for k, b in base.items():
        if k not in current:
            out[k] = b
            continue
        c = current[k]
        if isinstance(b, Mapping) and isinstance(c, Mapping):
            out[k] = add_counts(b, c)
        elif _is_number(b) and _is_number(c):
            out[k] = b + c
    return out


def _section(v: Any) -> dict[str, Any]:
    return dict(v) if isinstance(v, Mapping) else {}


def make_record(
    process: str,
    mission: str,
    stamp_s: float,
    wall_utc: datetime,
    *,
    restarts: int = 0,
    counters: Mapping[str, Any],
    refused: Mapping[str, Any] | None = None,
    dropped: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """One counters file's content, counts as given (already the whole mission's)."""
    return {
        "schema": SCHEMA,
        "process": process,
        "mission": mission,
        "stamp_s": float(stamp_s),
        "wall_utc": wall_utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        "restarts": int(restarts),
        "counters": dict(counters),
        "refused": dict(refused or {}),
        "dropped": dict(dropped or {}),
        "extra": dict(extra or {}),
    }


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


def read_counters(path: str | Path) -> dict[str, Any] | None:
    """The counters file at ``path`` (or ``path/counters.json`` for a folder), or None if it is not one."""
    path = Path(path)
    if path.is_dir():
        path = path / FILE_NAME
    data = load_json_state(path) if path.exists() else None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA or not isinstance(data.get("process"), str):
        return None
    for s in SECTIONS:
        data[s] = _section(data.get(s))
    return data


class CountersFile:
    """Writes one process's counters to ``data_dir/counters.json``, added to the previous runs' (module docstring).

    ``process``: the process's name ("vehicle", "topside", "link", "link-vehicle", "sim", "camera");
    ``clock``: a callable returning mission time (s) for ``stamp_s``; ``wall``: wall UTC for ``wall_utc``
    (injected so tests are deterministic); ``period_s``: :meth:`maybe_save`'s mission-time period;
    ``file_name``: for a process without a folder of its own (the simulator: ``sim-counters.json`` beside its
    state file).
    """

    def __init__(
        self,
        data_dir: str | Path,
        process: str,
        mission: str,
        *,
        clock: Callable[[], float],
        period_s: float = 10.0,
        wall: Callable[[], datetime] | None = None,
        file_name: str = FILE_NAME,
    ) -> None:
        self.path = Path(data_dir) / file_name
        self.process = process
        self.mission = mission
        self.clock = clock
        self.period_s = float(period_s)
        self._wall = wall or utc_now
        self.base: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        self.restarts = 0
        self.previous_extra: dict[str, Any] = {}
        self._last_save_s = -math.inf
        saved = read_counters(self.path)
        if saved is None:
            if self.path.exists():
                log.warning("%s is not a counters file of schema %d: counters start at 0", self.path, SCHEMA)
        elif saved["process"] != process or saved.get("mission") != mission:
            log.warning(
                "%s holds %s counters of mission %r, not %s of %r: counters start at 0",
                self.path,
                saved["process"],
                saved.get("mission"),
                process,
                mission,
            )
        else:
            self.base = {s: saved[s] for s in SECTIONS}
            r = saved.get("restarts")
            self.restarts = (int(r) if isinstance(r, (int, float)) and _is_number(r) else 0) + 1
            self.previous_extra = _section(saved.get("extra"))

    @property
    def resumed(self) -> bool:
        return self.restarts > 0

    def record(
        self,
        counters: Mapping[str, Any],
        refused: Mapping[str, Any] | None = None,
        dropped: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The file's content for this run's counts (added to the previous runs')."""
        now = {"counters": counters, "refused": refused or {}, "dropped": dropped or {}}
        total = {s: add_counts(self.base[s], now[s]) for s in SECTIONS}
        return make_record(
            self.process, self.mission, self.clock(), self._wall(), restarts=self.restarts, extra=extra, **total
        )

    def save(
        self,
        counters: Mapping[str, Any],
        refused: Mapping[str, Any] | None = None,
        dropped: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> bool:
        """Write the file now; False (logged) if it cannot be written -- never raises for I/O or bad numbers."""
        self._last_save_s = float(self.clock())
        try:
            save_json_atomic(self.path, self.record(counters, refused, dropped, extra))
            return True
        except (OSError, ValueError, TypeError) as exc:
            log.warning("cannot save the counters to %s: %s", self.path, exc)
            return False

    def due(self) -> bool:
        """True once ``period_s`` of mission time have passed since the last save (or before the first)."""
        return float(self.clock()) - self._last_save_s >= self.period_s

    def maybe_save(self, get: Callable[[], tuple]) -> bool:
        """Save ``get()`` (counters, refused, dropped[, extra]) if a period has passed; True if it saved."""
        if not self.due():
            return False
        return self.save(*get())
