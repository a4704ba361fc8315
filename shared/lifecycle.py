"""Process lifecycle helpers: end a process's loop cleanly on SIGINT / SIGTERM.

Theory of operation: every long-running process (sim, vehicle, link, topside)
loops until a :class:`threading.Event` is set, then shuts down and flushes what
must not be lost. :func:`stop_on_signals` turns Ctrl-C and SIGTERM into setting
that event instead of raising ``KeyboardInterrupt`` somewhere in the middle of
a write.

Invariants:

* Handlers are installed only in the main thread: Python allows nothing else,
  and tests run the same ``main`` in worker threads, stopping it with the
  event instead.
* The previous handlers are restored on leaving the block, so a second signal
  after shutdown behaves as it did before (and test runners keep their own).
* The shell's shutdown belongs *inside* the block: a second Ctrl-C during
  shutdown then only sets the event again rather than interrupting the flush.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stop_on_signals(stop: threading.Event | None = None,
                    signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> Iterator[threading.Event]:
    """Set ``stop`` (a new Event if None) on any of ``signals`` while the block runs; yield the Event.

    ``with stop_on_signals(stop) as stop: process.run(stop)``
    """
    stop = stop or threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
