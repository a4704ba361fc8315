"""Injected time.

Theory of operation: pure cores never read a clock; they are handed ``now``.
The shells that own loops take a :class:`Clock` and call ``now()`` and
``sleep()`` on it. Three implementations cover every mode of running:

* :class:`MonotonicClock` -- wall time since construction (field).
* :class:`ScaledClock` -- wall time multiplied by a factor (rehearsal with
  ``--time-scale K``); every process given the same factor agrees on rates.
* :class:`FakeClock` -- advanced by hand (unit tests, discrete-event experiments).

Invariant: ``now()`` never decreases.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds of mission time, monotonic."""

    def sleep(self, duration_s: float) -> None:
        """Block for ``duration_s`` seconds of mission time."""


class ScaledClock:
    """Mission time runs ``scale`` times faster than wall time."""

    def __init__(self, scale: float = 1.0, start_s: float = 0.0) -> None:
        if not scale > 0:
            raise ValueError(f"time scale must be > 0, got {scale!r}")
        self.scale = float(scale)
        self._origin = time.monotonic()
        self._start_s = float(start_s)

    def now(self) -> float:
        return self._start_s + (time.monotonic() - self._origin) * self.scale

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s / self.scale)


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
