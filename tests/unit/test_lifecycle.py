"""shared.lifecycle.stop_on_signals: signals set the stop event inside the block, old handlers come back after."""

import os
import signal
import threading

from corobot.shared.lifecycle import stop_on_signals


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


# A signal must never run its work inside the interrupted code: a handler that set the Event while the main
# thread held that Event's lock (inside its wait) waited for itself forever, and SIGTERM could not end it.
SIGNAL_DURING_WAIT = """
import os, random, signal, sys, threading, time
from corobot.shared.lifecycle import on_signals, stop_on_signals

random.seed(0)
with on_signals((signal.SIGUSR1,), lambda: None):  # an outer watch, as the link's blackout signal is
    for i in range(int(sys.argv[1])):
        with stop_on_signals() as stop:
            delay = random.uniform(0, 0.002)
            sender = threading.Thread(target=lambda: (time.sleep(delay), os.kill(os.getpid(), signal.SIGINT)))
            sender.start()
            while not stop.is_set():
                stop.wait(0)  # the main thread takes and leaves the Event's lock as fast as it can
            sender.join()
print("survived", flush=True)
"""


def test_a_stop_signal_during_the_events_wait_never_deadlocks():
    """Before the fix this hung at the first signal in 4 runs of 4 (and took a SIGKILL to end)."""
    import subprocess
    import sys

    try:
        done = subprocess.run(
            [sys.executable, "-c", SIGNAL_DURING_WAIT, "40"], capture_output=True, text=True, timeout=30
        )
    except subprocess.TimeoutExpired:
        raise AssertionError("a stop signal deadlocked the process: the handler waited for its own lock") from None
    assert done.returncode == 0 and done.stdout.strip() == "survived", done.stderr


def test_the_signal_thread_ends_when_the_last_block_leaves():
    from corobot.shared import lifecycle

    before = signal.set_wakeup_fd(-1)
    signal.set_wakeup_fd(before)
    with stop_on_signals() as stop:
        with stop_on_signals() as inner:
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.wait(2.0) and inner.wait(2.0)  # every block watching the signal is told
        thread = lifecycle._signal_thread._thread
    thread.join(2.0)
    assert not thread.is_alive() and lifecycle._signal_thread is None
    assert signal.set_wakeup_fd(before) == before  # the previous wakeup fd came back


# -- waits honour the stop event (shared.lifecycle.Stopped) -------------------------------------------------------

import socket  # noqa: E402
import time  # noqa: E402

import pytest  # noqa: E402

from corobot.shared.errors import ConfigError, FaultError  # noqa: E402
from corobot.shared.lifecycle import POLL_S, Stopped, wait_or_stop  # noqa: E402


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_wait_or_stop_sleeps_in_slices_and_raises_once_stopped():
    stop = threading.Event()
    t0 = time.monotonic()
    wait_or_stop(stop, 0.05)
    assert time.monotonic() - t0 >= 0.05
    threading.Timer(0.1, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(Stopped):
        wait_or_stop(stop, 30.0)
    assert time.monotonic() - t0 < 0.1 + POLL_S + 0.5


def test_opening_a_session_to_a_missing_hub_stops_at_once_on_the_event():
    pytest.importorskip("zenoh")
    from corobot.shared.zenoh_config import open_session

    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(Stopped):
        open_session(connect=[f"tcp/127.0.0.1:{_closed_port()}"], stop=stop, connect_timeout_s=30.0)
    assert time.monotonic() - t0 < 1.5


def test_a_missing_hub_is_a_fault_within_the_connect_timeout_naming_it():
    pytest.importorskip("zenoh")
    from corobot.shared.zenoh_config import open_session

    endpoint = f"tcp/127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    with pytest.raises(FaultError) as err:
        open_session(connect=[endpoint], connect_timeout_s=0.5, network="vehicle")
    assert time.monotonic() - t0 < 10.0
    assert f"no Zenoh hub answered at {endpoint} on the vehicle network (--connect) within 0.5 s" in str(err.value)
    assert ".rs:" not in str(err.value)


def test_a_port_in_use_is_a_fault_naming_the_endpoint_and_flag():
    pytest.importorskip("zenoh")
    from corobot.shared.zenoh_config import open_session

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(FaultError) as err:
            open_session(listen=[endpoint], network="topside", flags="--topside-")
    assert str(err.value).startswith(
        f"cannot listen on {endpoint} on the topside network (--topside-listen): the port is already in use"
    )


def test_no_endpoint_at_all_is_a_config_error():
    from corobot.shared.zenoh_config import open_session

    with pytest.raises(ConfigError, match="give --vehicle-listen ENDPOINT"):
        open_session(flags="--vehicle-")


def test_a_stopped_open_leaves_no_thread_inside_zenoh():
    # A helper thread still inside zenoh.open when the interpreter finalises aborts the process
    # (exit 134, "FATAL: exception not rethrown"): a stopped open must have ended it before it returns.
    pytest.importorskip("zenoh")
    from corobot.shared.zenoh_config import open_session

    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    with pytest.raises(Stopped):
        open_session(connect=[f"tcp/127.0.0.1:{_closed_port()}"], stop=stop, connect_timeout_s=30.0)
    assert [t.name for t in threading.enumerate() if t.name == "zenoh-open"] == []


def test_a_hub_that_starts_late_is_reached_by_a_later_slice():
    pytest.importorskip("zenoh")
    from corobot.shared.zenoh_config import OPEN_SLICE_S, open_session

    port = _closed_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    hub: dict = {}
    timer = threading.Timer(3 * OPEN_SLICE_S, lambda: hub.setdefault("s", open_session(listen=[endpoint])))
    timer.start()
    try:
        client = open_session(connect=[endpoint], connect_timeout_s=10.0)
        client.close()
    finally:
        timer.join()
        hub["s"].close()


def test_a_signal_that_cannot_be_watched_leaves_nothing_behind():
    import pytest

    from corobot.shared import lifecycle

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises((OSError, ValueError)):
        with lifecycle.on_signals((signal.SIGTERM, signal.SIGKILL), lambda: None):  # SIGKILL cannot be caught
            pass
    assert signal.getsignal(signal.SIGTERM) == before and lifecycle._signal_thread is None
