"""Rate-limited warnings: one place for "say it once, then at most once a period, with how many were held back".

Theory of operation: :class:`RateGate` is the pure core. Per *kind* of event it admits the first one, then
at most one per ``period_s`` of the time it is handed, and on each admission says how many of that kind it
held back since the last one. It reads no clock: cores pass their mission time, shells
:class:`RateLimitedLog`'s clock (monotonic by default). A flood of bad input so costs one log line a period,
never a line per item.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable


class RateGate:
    """Admit the first event of each kind, then at most one per ``period_s``."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def admit(self, kind: str, now_s: float) -> int | None:
        """None to hold this event back; else how many of ``kind`` were held back since the last admitted."""
        last = self._last.get(kind, -math.inf)
        if now_s - last < self.period_s:
            self._held[kind] = self._held.get(kind, 0) + 1
            return None
        self._last[kind] = now_s
        return self._held.pop(kind, 0)

    def since_last(self, kind: str, now_s: float) -> float:
        """Seconds since ``kind`` was last admitted (inf if never)."""
        return now_s - self._last.get(kind, -math.inf)


class RateLimitedLog:
    """``log(level, kind, msg, *args)``: the first line of each kind, then one per ``period_s`` saying how many
    like it were held back. ``now``: the clock (seconds), injected so tests and cores need no real time."""

    def __init__(
        self, logger: logging.Logger, period_s: float = 10.0, *, now: Callable[[], float] = time.monotonic
    ) -> None:
        self._log = logger
        self._gate = RateGate(period_s)
        self._now = now

    def __call__(self, level: int, kind: str, msg: str, *args: Any) -> bool:
        """Log unless held back; True if a line was written."""
        t = self._now()
        gap = self._gate.since_last(kind, t)
        held = self._gate.admit(kind, t)
        if held is None:
            return False
        if held:
            msg += " (and %d more like it in the last %.0f s)"
            args = (*args, held, gap)
        self._log.log(level, msg, *args)
        return True
