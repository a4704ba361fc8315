"""A flood of malformed payloads on every key the station and the relay subscribe to: no crash, bounded memory.

Runs ``benchmarks/bench_flood.py`` smaller (2 x 10^4 payloads per key instead of 10^5): the topside station
and the link relay as separate processes over real Zenoh on 127.0.0.1, seeded garbage (random bytes, msgpack
of the wrong shape, fake authentication envelopes) round-robin over the keys, RSS from /proc before (after a
warm-up) and after. Before the inboxes were bounded (shared/inbox.py) the relay grew by about half and peaked
at several times its size.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import bench_flood  # noqa: E402

N_PER_KEY = 20_000


@pytest.mark.parametrize("insecure", [False, True], ids=["keyed", "insecure"])
def test_flood_of_garbage_crashes_nothing_and_memory_stays_bounded(tmp_path, insecure, monkeypatch):
    # The same absolute warm-up as the benchmark's 10^5 run (5 % of it: 5000 payloads per key), so the
    # allocator's first growth on each refusal path is not read as growth with the flood.
    monkeypatch.setattr(bench_flood, "WARMUP_FRACTION", 0.25)
    targets = bench_flood.run(N_PER_KEY, seed=3, insecure=insecure, workdir=tmp_path, echo=False)
    report = {
        t.name: (
            t.published,
            round(t.rss_before_mb, 1),
            round(t.rss_after_mb, 1),
            round(t.peak_mb, 1),
            t.exit_code,
            t.drops,
        )
        for t in targets
    }
    assert [t.name for t in targets] == ["topside", "link"], report
    for t in targets:
        assert t.exit_code == 0, report  # stopped by SIGINT, cleanly: it never crashed
        assert t.published == N_PER_KEY * len(t.keys), report
        # Bounded, not proportional to the flood: what may remain is what a full inbox held (4 MiB of
        # payloads plus their objects, which Python keeps from the OS). The unbounded inbox grew the relay
        # by 22 MB at this size (30-280 MB at 10^5 per key); the 10 % target is the 10^5 benchmark's.
        assert t.rss_after_mb - t.rss_before_mb < 12.0, report
        assert "Traceback" not in t.log.read_text(), report
