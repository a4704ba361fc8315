"""shared.lifecycle.stop_on_signals: signals set the stop event inside the block, old handlers come back after."""

import os
import signal
import threading

from shared.lifecycle import stop_on_signals


def test_sigterm_sets_the_event_and_handlers_are_restored():
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with stop_on_signals() as stop:
        assert not stop.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(2.0)
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_given_event_is_the_one_yielded():
    mine = threading.Event()
    with stop_on_signals(mine) as stop:
        assert stop is mine


def test_outside_the_main_thread_installs_nothing():
    seen = {}

    def worker():
        before = signal.getsignal(signal.SIGINT)
        with stop_on_signals() as stop:
            seen["handler_unchanged"] = signal.getsignal(signal.SIGINT) is before
            seen["event"] = isinstance(stop, threading.Event)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == {"handler_unchanged": True, "event": True}
