"""Injected time.

Theory of operation: pure cores never read a clock; they are handed ``now``.
The shells that own loops take a :class:`Clock` and call ``now()`` and
``sleep()`` on it. Three implementations cover every mode of running:

* :class:`MonotonicClock` -- wall time since construction (field).
* :class:`ScaledClock` -- wall time multiplied by a factor (rehearsal with
  ``--time-scale K``); every process given the same factor agrees on rates.
* :class:`ResumableClock` -- a scaled clock whose mission time goes on across
  restarts: it starts from the mission time saved in a small JSON state file
  in the process's data folder (or a later time the caller knows of, e.g. the
  latest stamp in its stores) and saves it there every few wall seconds and on
  :meth:`~ResumableClock.close`, atomically (write a temporary file, then
  rename), so a ``kill -9`` loses at most one saving period. The time a process
  is down does not count: mission time is the sum of the processes' running
  times (wall-clock jumps cannot move it, and a restart with another
  ``--time-scale`` still adds up).
* :class:`FakeClock` -- advanced by hand (unit tests, discrete-event experiments).

Invariant: ``now()`` never decreases, also across a :class:`ResumableClock` restart
(up to one saving period lost by a kill -9, which callers cover with ``at_least_s``).
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Protocol

log = logging.getLogger(__name__)


class Clock(Protocol):
    def now(self) -> float:
        """Seconds of mission time, monotonic."""

    def sleep(self, duration_s: float) -> None:
        """Block for ``duration_s`` seconds of mission time."""


class ScaledClock:
    """Mission time runs ``scale`` times faster than wall time."""

    def __init__(
        self, scale: float = 1.0, start_s: float = 0.0, *, monotonic: Callable[[], float] = time.monotonic
    ) -> None:
        if not scale > 0:
            raise ValueError(f"time scale must be > 0, got {scale!r}")
        self.scale = float(scale)
        self._monotonic = monotonic
        self._origin = monotonic()
        self._start_s = float(start_s)

    @property
    def start_s(self) -> float:
        """Mission time at construction."""
        return self._start_s

    def now(self) -> float:
        return self._start_s + (self._monotonic() - self._origin) * self.scale

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s / self.scale)


def save_json_atomic(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` so a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w") as f:
        f.write(json.dumps(data, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_json_state(path: str | Path) -> Any | None:
    """The JSON in ``path``, or None if it is missing or unreadable (logged: the caller starts afresh)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("cannot read the state file %s (%s): starting without it", path, exc)
        return None


def saved_mission_time(path: str | Path) -> float:
    """The mission time a :class:`ResumableClock` saved in ``path``, or 0.0 if there is none."""
    state = load_json_state(path)
    value = state.get("mission_time_s") if isinstance(state, dict) else None
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0:
        return float(value)
    if state is not None:
        log.warning("state file %s has no usable mission_time_s: mission time starts at 0", path)
    return 0.0


class ResumableClock(ScaledClock):
    """A :class:`ScaledClock` that resumes mission time from ``path`` and keeps it there.

    Starts at ``max(saved time, at_least_s)``. Saves ``{"mission_time_s", "scale", "saved_at"}``
    every ``save_every_wall_s`` wall seconds (a daemon thread, when ``autosave``) and on
    :meth:`save`/:meth:`close`; the saved time never goes back. ``now()`` does no I/O.
    """

    def __init__(
        self,
        path: str | Path,
        scale: float = 1.0,
        *,
        at_least_s: float = 0.0,
        save_every_wall_s: float = 2.0,
        autosave: bool = True,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if not save_every_wall_s > 0:
            raise ValueError(f"save_every_wall_s must be > 0, got {save_every_wall_s!r}")
        self.path = Path(path)
        self.saved_s = saved_mission_time(self.path)
        super().__init__(scale, max(self.saved_s, float(at_least_s)), monotonic=monotonic)
        self.resumed = self.start_s > 0
        self.save_every_wall_s = float(save_every_wall_s)
        self._save_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.save()
        if autosave:
            self._thread = threading.Thread(target=self._autosave, name="clock-save", daemon=True)
            self._thread.start()

    def save(self) -> float:
        """Write the current mission time to the state file (errors logged, not raised); return it."""
        with self._save_lock:
            t = max(self.now(), self.saved_s)
            try:
                save_json_atomic(self.path, {"mission_time_s": t, "scale": self.scale, "saved_at": time.time()})
                self.saved_s = t
            except OSError as exc:
                log.warning("cannot save the mission time to %s: %s", self.path, exc)
            return t

    def _autosave(self) -> None:
        while not self._stop.wait(self.save_every_wall_s):
            self.save()

    def close(self) -> float:
        """Stop saving periodically, save once more; return the saved mission time. Idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5)
        return self.save()


class MonotonicClock(ScaledClock):
    """Real time: a scaled clock with scale 1."""

    def __init__(self) -> None:
        super().__init__(1.0)


class FakeClock:
    """A clock you advance by hand. ``sleep`` advances it (so shells run instantly)."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._now = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._now

    def advance(self, duration_s: float) -> float:
        if duration_s < 0:
            raise ValueError("a clock cannot go backwards")
        with self._lock:
            self._now += duration_s
            return self._now

    def set(self, now_s: float) -> None:
        with self._lock:
            if now_s < self._now:
                raise ValueError("a clock cannot go backwards")
            self._now = float(now_s)

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self.advance(duration_s)
