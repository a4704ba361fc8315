"""The rehearsal report and the fault matrix read the processes' counters files (shared/counters_file.py),
not their log lines: a crafted mission folder, with logs that say otherwise, gives the files' numbers."""

from __future__ import annotations

from datetime import datetime, timezone

from corobot.link.counters import link_record
from corobot.shared.clock import FakeClock, save_json_atomic
from corobot.shared.counters_file import CountersFile
from corobot.sim.rehearsal.report import _fmt_refusals, process_counters, refusals_summary
from tests.harness.faults import counted_drops, last_refusals, mavlink_refused

WALL = datetime(2026, 12, 20, tzinfo=timezone.utc)


def crafted_folder(out):
    clock = FakeClock(100.0)
    link_reasons = {"forged": 0, "replayed": 0, "unkeyed": 0, "malformed": 0, "other-run": 0, "future": 0}
    # the vehicle: two lifetimes (a kill -9 between them), each counted from zero
    v1 = CountersFile(out / "vehicle", "vehicle", "m", clock=clock.now, wall=lambda: WALL)
    v1.save(
        {"steps": 20},
        {"link": {**link_reasons, "forged": 7, "unkeyed": 3}, "camera": {}, "mavlink": {"forged": 200, "replayed": 0}},
        {"malformed": 4, "inbox": 0},
    )
    clock.advance(50.0)
    v2 = CountersFile(out / "vehicle", "vehicle", "m", clock=clock.now, wall=lambda: WALL)
    v2.save(
        {"steps": 50},
        {"link": {**link_reasons, "replayed": 10}, "camera": {"stale": 2}, "mavlink": {"forged": 56, "replayed": 0}},
        {"malformed": 1, "inbox": 9},
    )
    t = CountersFile(out / "topside", "topside", "m", clock=clock.now, wall=lambda: WALL)
    t.save({"requests": 5, "malformed": 11}, {"link": {**link_reasons, "other-run": 10}}, {"malformed": 11})
    stats = {
        "time_s": 150.0,
        "restarts": 0,
        "inbox_dropped": 2,
        "rejected": {
            "vehicle": {"total": 30, "by_reason": {"bad-key": 30}},
            "topside": {"total": 5, "by_reason": {"undecodable": 5}},
        },
    }
    save_json_atomic(out / "link" / "counters.json", link_record("link", "m", stats, mission_start_s=0.0))
    # log lines that disagree: a reader of logs would find other numbers
    (out / "vehicle" / "vehicle.log").write_text(
        "2026-12-20 00:00:00,000 INFO vehicle node stopped at step 3: {}; link messages refused "
        "(authentication): forged=999 replayed=999 unkeyed=0 malformed=0; malformed: 999\n"
    )


def test_the_fault_harness_reads_the_counters_files(tmp_path):
    out = tmp_path / "m"
    crafted_folder(out)
    assert last_refusals(out, "vehicle") == {
        "forged": 7,
        "replayed": 10,
        "unkeyed": 3,
        "malformed": 0,
        "other-run": 0,
        "future": 0,
    }  # both lifetimes added up
    assert sum(last_refusals(out, "topside").values()) == 10
    assert mavlink_refused(out, "forged") == 256
    assert counted_drops(out) == {
        "vehicle_refused": 20,
        "vehicle_malformed": 5,
        "topside_refused": 10,
        "topside_malformed": 11,
        "relay_rejected": 35,
    }


def test_a_folder_without_counters_files_counts_nothing(tmp_path):
    assert last_refusals(tmp_path, "vehicle") is None and mavlink_refused(tmp_path) is None
    assert counted_drops(tmp_path) == {
        "vehicle_refused": 0,
        "vehicle_malformed": 0,
        "topside_refused": 0,
        "topside_malformed": 0,
        "relay_rejected": 0,
    }


def test_the_report_sums_what_each_process_refused_and_dropped(tmp_path):
    out = tmp_path / "m"
    crafted_folder(out)
    (out / "sim-counters.json").write_text("{garbage")  # unreadable: left out, not raised
    counters = process_counters(out)
    assert sorted(counters) == ["link", "topside", "vehicle"]
    summary = refusals_summary(counters)
    assert summary["vehicle"] == {"refused": 20 + 256 + 2, "dropped": 14, "restarts": 1}
    assert summary["topside"] == {"refused": 10, "dropped": 11, "restarts": 0}
    assert summary["link"] == {"refused": 35, "dropped": 2, "restarts": 0}
    assert _fmt_refusals(summary) == (
        "  refused / dropped (counters.json): vehicle 278/14 over 2 runs, topside 10/11, link 35/2"
    )
