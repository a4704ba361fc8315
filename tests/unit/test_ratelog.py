"""shared.ratelog: the first event of a kind passes, then one per period, saying how many were held back
(hand-computed sequences on a fake clock)."""

import logging

from corobot.shared.ratelog import RateGate, RateLimitedLog


def test_gate_admits_first_then_one_per_period_with_the_held_count():
    gate = RateGate(10.0)
    assert [gate.admit("a", t) for t in (0.0, 1.0, 9.99, 10.0, 15.0, 25.0)] == [0, None, None, 2, None, 1]


def test_kinds_are_independent():
    gate = RateGate(10.0)
    assert gate.admit("a", 0.0) == 0 and gate.admit("b", 1.0) == 0 and gate.admit("a", 2.0) is None


def test_log_says_how_many_like_it_it_held_back(caplog):
    now = [100.0]
    ratelog = RateLimitedLog(logging.getLogger("t.ratelog"), 10.0, now=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="t.ratelog"):
        for t in (100.0, 101.0, 102.0, 112.0):
            now[0] = t
            ratelog(logging.WARNING, "flood", "bad %s", "frame")
    assert [r.getMessage() for r in caplog.records] == ["bad frame", "bad frame (and 2 more like it in the last 12 s)"]
