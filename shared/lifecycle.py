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
* Every wait inside the block (for the autopilot, for a Zenoh hub, for input)
  looks at the event at least every :data:`POLL_S` seconds, so a signal ends
  the process within a second at any time. A wait that cannot finish its job
  raises :class:`Stopped`, which the command line reports as a clean stop.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Every corobot process answers this signal by writing every thread's Python stack to its standard error
#: (:func:`install_stack_dump`): ``kill -USR2 PID`` says where a stuck process is stuck, and ``rehearse``
#: sends it to a process that did not stop in time before killing it.
STACK_DUMP_SIGNAL = signal.SIGUSR2
POLL_S = 0.2  # the longest slice a wait may sleep before looking at the stop event again


#: A stop signal that arrived before any :func:`stop_on_signals` block (while the process still imported):
#: its number, or 0. See :func:`install_early_handlers`.
_early_signal = 0


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a :func:`stop_on_signals` block: ends the process like Ctrl-C (status 143)."""


def _on_early_signal(signum, frame):
    global _early_signal
    _early_signal = signum
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def install_early_handlers() -> None:
    """SIGINT and SIGTERM before a command's own handlers: raise KeyboardInterrupt (:class:`Terminated` for
    SIGTERM) *and* remember the signal, so that one swallowed during an import (a library's broad
    ``except``) is not lost: :func:`stop_on_signals` then starts stopped, and :func:`early_signal` says so."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _on_early_signal)


def install_stack_dump() -> None:
    """On :data:`STACK_DUMP_SIGNAL`, write every thread's stack to standard error and carry on.

    :mod:`faulthandler` writes from the C signal handler, so the dump comes even while the main thread is
    blocked inside a library call, where a Python-level handler would never run."""
    import faulthandler

    faulthandler.register(STACK_DUMP_SIGNAL, all_threads=True, chain=False)


def early_signal() -> int:
    """The stop signal that arrived outside a :func:`stop_on_signals` block, or 0."""
    return _early_signal


class Stopped(Exception):
    """A stop (SIGINT / SIGTERM / the stop event) arrived while waiting; the process ends cleanly (status 0)."""


def wait_or_stop(stop: threading.Event | None, seconds: float) -> None:
    """Sleep ``seconds`` (wall) in slices of at most :data:`POLL_S`; raise :class:`Stopped` once ``stop`` is set."""
    import time

    end = time.monotonic() + max(0.0, seconds)
    while True:
        if stop is not None and stop.is_set():
            raise Stopped("stopped while waiting")
        left = end - time.monotonic()
        if left <= 0:
            return
        if stop is not None:
            stop.wait(min(POLL_S, left))
        else:
            time.sleep(min(POLL_S, left))


class _SignalThread:
    """Runs the callbacks of the signals :func:`on_signals` watches, on a thread of its own.

    Why a thread: Python runs a signal handler in the main thread, between any two bytecodes of whatever
    it was doing. A handler that takes a lock the interrupted code holds waits for itself forever --
    ``threading.Event.set`` from a handler, while the main thread is inside that Event's ``wait`` (its
    Condition's Lock is held for a few bytecodes of every call), hangs the process, and SIGTERM then runs
    the same handler and hangs too (cpython#126434 is this for multiprocessing's Event). So the Python
    handler does nothing; the C handler writes the signal's number to a pipe (``signal.set_wakeup_fd``),
    and this thread reads it and runs the callbacks, which may take any lock.

    One per process while any block watches (the wakeup fd is the process's); the last block to leave
    gives the previous wakeup fd back and the thread ends.
    """

    def __init__(self) -> None:
        import os

        self._read, self._write = os.pipe()
        os.set_blocking(self._write, False)  # the C handler must never block
        self.callbacks: dict[int, list[Callable[[], object]]] = {}
        self._previous_fd = signal.set_wakeup_fd(self._write)
        self._thread = threading.Thread(target=self._run, name="signals", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import os

        while data := os.read(self._read, 512):
            for signum in data:
                for callback in list(self.callbacks.get(signum, ())):
                    try:
                        callback()
                    except Exception:  # noqa: BLE001 - one failing callback must not end every later signal
                        import traceback

                        traceback.print_exc()
        os.close(self._read)

    def close(self) -> None:
        import os

        signal.set_wakeup_fd(self._previous_fd)
        os.close(self._write)  # the thread reads the end of the pipe and ends


_signal_thread: _SignalThread | None = None


def _ignore(signum, frame) -> None:
    """The Python-level handler of a watched signal: nothing (the signal thread acts; see _SignalThread)."""


@contextmanager
def on_signals(signals: tuple[signal.Signals, ...], callback: Callable[[], object]) -> Iterator[None]:
    """Call ``callback()`` (on the signal thread, :class:`_SignalThread`) on each of ``signals`` while the
    block runs; their previous handlers come back after. Outside the main thread it installs nothing."""
    global _signal_thread
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _signal_thread is None:
        _signal_thread = _SignalThread()
    else:
        signal.set_wakeup_fd(_signal_thread._write)  # in case a library (asyncio's loop) took it meanwhile
    thread = _signal_thread
    previous = {}
    try:  # a signal that cannot be watched (signal.signal raises) leaves nothing of this block behind
        for sig in signals:
            previous[sig] = signal.signal(sig, _ignore)
            thread.callbacks.setdefault(int(sig), []).append(callback)
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
            thread.callbacks[int(sig)].remove(callback)
        if not any(thread.callbacks.values()):
            thread.close()
            _signal_thread = None


@contextmanager
def stop_on_signals(
    stop: threading.Event | None = None, signals: tuple[signal.Signals, ...] = STOP_SIGNALS
) -> Iterator[threading.Event]:
    """Set ``stop`` (a new Event if None) on any of ``signals`` while the block runs; yield the Event.

    ``with stop_on_signals(stop) as stop: process.run(stop)``
    """
    stop = stop or threading.Event()
    with on_signals(signals, stop.set):
        if _early_signal and threading.current_thread() is threading.main_thread():
            stop.set()  # it came while we were still importing: stop at the first wait
        yield stop
