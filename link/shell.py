"""What the relay (:mod:`link.relay`) and a split side (:mod:`link.split`) share as process shells.

Theory of operation: each shell owns a sans-IO core (``next_deadline()``,
``mission_start_s``), a clock, a bounded inbox its Zenoh callbacks (and, split,
its serial reader) fill, and a data folder for its counters. The loop is the
same: wait for an item or the core's next deadline, at most ``poll_s`` wall
seconds (mission time runs ``scale`` times faster), hand what came to
``_advance_with``, until ``stop`` or ``exit_after_s`` of mission time.
Subclasses supply the core, ``_advance_with``, ``_exit_after_s``, the
counters record and, optionally, ``_after_step`` (a split side raises there
when its modem port failed).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from typing import Any, Protocol

from corobot.shared.clock import save_json_atomic
from corobot.shared.lifecycle import stop_on_signals

log = logging.getLogger("corobot.link")


class LinkShell:
    """The loop, stepping and counter saving of a link process (module docstring)."""

    scale: float = 1.0
    poll_s: float = 0.1
    # set by each subclass's __init__
    core: Any
    clock: Any
    _inbox: Any
    _ratelog: Any
    _counters_path: Any

    def _exit_after_s(self) -> float | None:
        raise NotImplementedError

    def _counters_record(self, stats: dict[str, Any]) -> dict[str, Any]:
        raise NotImplementedError

    def _advance_with(self, items: list) -> None:
        """Hand what was received (inbox items, in arrival order) to the core and act on its outputs."""
        raise NotImplementedError

    _inbox_dropped_logged = 0

    def _drain_and_advance(self, items: list | None = None) -> None:
        """Everything waiting in the inbox, after ``items``, to :meth:`_advance_with`; an inbox that
        overflowed since last time is logged (rate limited)."""
        items = items or []
        while True:
            try:
                items.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        if self._inbox.dropped != self._inbox_dropped_logged:
            self._ratelog(
                logging.WARNING,
                "inbox-full",
                "inbox full (%d items): dropped %d received so far (a flood on a subscribed key?)",
                self._inbox.max_items,
                self._inbox.dropped,
            )
            self._inbox_dropped_logged = self._inbox.dropped
        self._advance_with(items)

    def _after_step(self) -> None:
        """Called after every step: raise to end the loop (a FaultError: one line, status 1)."""

    def run(self, stop: threading.Event) -> None:
        """Step until ``stop`` is set or ``exit_after_s`` of mission time have passed."""
        exit_after = self._exit_after_s()
        end = math.inf if exit_after is None else self.core.mission_start_s + exit_after
        while not stop.is_set():
            if self.clock.now() >= end:
                log.info("exit after %.6g s of mission time", exit_after)
                break
            self.step(until_s=end)
            self._after_step()

    def step(self, until_s: float = math.inf) -> None:
        """Wait for an item or the core's next deadline (at most ``poll_s`` wall seconds), then process."""
        deadline = self.core.next_deadline()
        target = min(until_s, deadline if deadline is not None else math.inf)
        wait = min(self.poll_s, max(0.0, (target - self.clock.now()) / self.scale))
        items = []
        try:
            items.append(self._inbox.get(timeout=wait) if wait > 0 else self._inbox.get_nowait())
        except queue.Empty:
            pass
        self._drain_and_advance(items)

    def _save_counters(self, stats: dict[str, Any]) -> None:
        """Keep the counters so far in the data folder (every stats report and at shutdown): a restart adds
        to them."""
        if self._counters_path is None:
            return
        try:
            save_json_atomic(self._counters_path, self._counters_record(stats))
        except (OSError, ValueError) as exc:
            self._ratelog(
                logging.WARNING, "save-counters", "cannot save the counters to %s: %s", self._counters_path, exc
            )


class _Process(Protocol):
    def setup(self, stop: threading.Event | None = None) -> None: ...
    def run(self, stop: threading.Event) -> None: ...
    def shutdown(self) -> Any: ...


def run_until_stopped(process: _Process, stop: threading.Event | None = None, out: list | None = None) -> int:
    """Set up and run ``process`` until SIGINT/SIGTERM or ``stop``, always shutting it down; exit status 0.

    ``out``: if given, the process is appended to it (tests read its stats)."""
    if out is not None:
        out.append(process)
    with stop_on_signals(stop) as stop:
        try:
            process.setup(stop)
            process.run(stop)
        finally:
            process.shutdown()
    return 0
