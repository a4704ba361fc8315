"""shared.inbox.BoundedInbox: bounded in items and bytes, tail drop counted, FIFO, get like SimpleQueue."""

import queue
import threading
import time

import pytest

from corobot.shared.inbox import BoundedInbox


def test_bounded_in_items_drops_the_new_one_and_counts_it():
    box = BoundedInbox(max_items=3, max_bytes=1000)
    assert [box.put(i, 1) for i in range(5)] == [True, True, True, False, False]
    assert (box.dropped, box.dropped_bytes, box.qsize()) == (2, 2, 3)
    assert [box.get_nowait() for _ in range(3)] == [0, 1, 2]
    with pytest.raises(queue.Empty):
        box.get_nowait()
    assert box.put("again", 1)  # room again once drained


def test_bounded_in_bytes():
    box = BoundedInbox(max_items=100, max_bytes=10)
    assert box.put("a", 6) and not box.put("b", 6) and box.put("c", 4)
    assert box.queued_bytes == 10 and box.dropped == 1
    box.get_nowait()
    assert box.queued_bytes == 4


def test_get_waits_for_a_put_and_times_out_empty():
    box = BoundedInbox()
    t0 = time.monotonic()
    with pytest.raises(queue.Empty):
        box.get(timeout=0.05)
    assert time.monotonic() - t0 >= 0.04
    threading.Timer(0.05, box.put, args=("x", 1)).start()
    assert box.get(timeout=5) == "x"


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError):
        BoundedInbox(max_items=0)
