"""The counters file every process writes (shared/counters_file.py): its schema, and counts that add up
across a restart, under a fake clock."""

from __future__ import annotations

import json
from datetime import datetime, timezone

import pytest

from corobot.shared.clock import FakeClock
from corobot.shared.counters_file import CountersFile, add_counts, read_counters

WALL = datetime(2026, 12, 20, 15, 0, 0, tzinfo=timezone.utc)


def make(tmp_path, clock, process="vehicle", mission="m1", **kw):
    return CountersFile(tmp_path, process, mission, clock=clock.now, wall=lambda: WALL, **kw)


def test_the_file_has_the_documented_schema(tmp_path):
    clock = FakeClock(12.5)
    f = make(tmp_path, clock)
    assert f.save({"steps": 3}, {"link": {"forged": 1}}, {"inbox": 2}, {"step": 3})
    data = json.loads((tmp_path / "counters.json").read_text())
    assert data == {
        "schema": 1,
        "process": "vehicle",
        "mission": "m1",
        "stamp_s": 12.5,
        "wall_utc": "2026-12-20T15:00:00.000000Z",
        "restarts": 0,
        "counters": {"steps": 3},
        "refused": {"link": {"forged": 1}},
        "dropped": {"inbox": 2},
        "extra": {"step": 3},
    }
    assert [p.name for p in tmp_path.iterdir()] == ["counters.json"]  # the atomic write leaves no temp file


def test_a_restart_adds_its_counts_to_the_previous_runs(tmp_path):
    clock = FakeClock(0.0)
    first = make(tmp_path, clock)
    clock.advance(30.0)
    first.save(
        {"steps": 10, "labels": 2},
        {"link": {"forged": 4, "replayed": 0}, "camera": {"stale": 1}},
        {"inbox": 5},
        {"step": 10},
    )
    # killed here; the restarted process counts from zero again
    second = make(tmp_path, clock)
    assert second.resumed and second.restarts == 1 and second.previous_extra == {"step": 10}
    clock.advance(20.0)
    second.save({"steps": 7, "commands": 1}, {"link": {"forged": 1, "replayed": 3}}, {"inbox": 0}, {"step": 17})
    data = read_counters(tmp_path)
    assert data["restarts"] == 1 and data["stamp_s"] == 50.0
    assert data["counters"] == {"steps": 17, "labels": 2, "commands": 1}
    assert data["refused"] == {"link": {"forged": 5, "replayed": 3}, "camera": {"stale": 1}}
    assert data["dropped"] == {"inbox": 5}
    assert data["extra"] == {"step": 17}  # not a count: the current run's alone
    # saving twice in one run does not add the run to itself
    second.save({"steps": 8, "commands": 1}, {"link": {"forged": 1, "replayed": 3}}, {"inbox": 0})
    assert read_counters(tmp_path)["counters"]["steps"] == 18
    third = make(tmp_path, clock)
    third.save({"steps": 1})
    data = read_counters(tmp_path)
    assert data["restarts"] == 2 and data["counters"]["steps"] == 19 and data["refused"]["link"]["forged"] == 5


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        "[1, 2]",
        json.dumps({"schema": 99, "process": "vehicle"}),
        json.dumps({"schema": 1, "process": "topside", "mission": "m1", "counters": {"steps": 100}}),
        json.dumps({"schema": 1, "process": "vehicle", "mission": "other", "counters": {"steps": 100}}),
    ],
)
def test_a_file_not_of_this_process_and_mission_starts_at_zero(tmp_path, content):
    (tmp_path / "counters.json").write_text(content)
    f = make(tmp_path, FakeClock(1.0))
    assert not f.resumed
    f.save({"steps": 1})
    assert read_counters(tmp_path)["counters"] == {"steps": 1}


def test_bad_sections_in_a_saved_file_are_ignored_not_raised(tmp_path):
    (tmp_path / "counters.json").write_text(
        json.dumps(
            {"schema": 1, "process": "vehicle", "mission": "m1", "counters": [1], "refused": "x", "restarts": "y"}
        )
    )
    f = make(tmp_path, FakeClock(1.0))
    assert f.restarts == 1
    f.save({"steps": 2}, {"link": {"forged": 1}})
    data = read_counters(tmp_path)
    assert data["counters"] == {"steps": 2} and data["refused"] == {"link": {"forged": 1}}


def test_maybe_save_saves_once_a_period_of_mission_time(tmp_path):
    clock = FakeClock(0.0)
    f = make(tmp_path, clock, period_s=10.0)
    calls = []

    def get():
        calls.append(clock.now())
        return {"n": len(calls)}, {}, {}

    assert f.maybe_save(get)  # the first one at once
    clock.advance(9.9)
    assert not f.maybe_save(get)
    clock.advance(0.1)
    assert f.maybe_save(get)
    assert calls == [0.0, pytest.approx(10.0)]


def test_an_unwritable_folder_is_logged_not_raised(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    f = CountersFile(blocker, "vehicle", "m1", clock=lambda: 0.0)
    assert f.save({"n": 1}) is False
    assert "cannot save the counters" in caplog.text


def test_add_counts_by_hand():
    assert add_counts(
        {"a": 1, "b": {"x": 2}, "only_base": 3, "s": "old"}, {"a": 2, "b": {"x": 1, "y": 1}, "s": "new"}
    ) == {"a": 3, "b": {"x": 3, "y": 1}, "only_base": 3, "s": "new"}


def test_the_link_writes_the_same_schema_and_a_restart_reads_it_back(tmp_path):
    from corobot.link.counters import link_counters, link_record

    stats = {
        "time_s": 50.0,
        "elapsed_s": 50.0,
        "final": False,
        "next_wire_id": 41,
        "restarts": 2,
        "rejected": {"vehicle": {"total": 3, "by_reason": {"forged": 3}}},
        "inbox_dropped": 7,
        "filtered": {"bad-key": 1},
        "directions": {"up": {"offered": {"messages": 3}}},
    }
    rec = link_record("link-vehicle", "demo", stats, mission_start_s=5.0, side="vehicle")
    (tmp_path / "counters.json").write_text(json.dumps(rec))
    data = read_counters(tmp_path)
    assert data["process"] == "link-vehicle" and data["mission"] == "demo" and data["stamp_s"] == 50.0
    assert data["restarts"] == 2 and data["counters"] == stats
    assert data["refused"] == {"rejected": {"vehicle": {"forged": 3}}, "filtered": {"bad-key": 1}}
    assert data["dropped"] == {"inbox_dropped": 7}
    assert link_counters(data) == {"mission": "demo", "side": "vehicle", "stats": stats, "mission_start_s": 5.0}


def test_the_simulator_keeps_its_counters_beside_its_state_file_across_a_restart(tmp_path):
    from corobot.sim.autopilot.server import SimServer, SimServerConfig

    config = SimServerConfig(state_file=str(tmp_path / "sim-state.json"), mission_id="m1")
    clock = FakeClock(5.0)
    first = SimServer(config, clock)
    first.messages_handled, first.bad_packets = 30, 2
    first.save_state()
    clock.advance(10.0)
    second = SimServer(config, clock)  # restarted: counts from zero, the file adds them up
    second.messages_handled, second.refused_signatures = 4, 3
    second.save_state()
    data = read_counters(tmp_path / "sim-counters.json")
    assert data["process"] == "sim" and data["mission"] == "m1" and data["restarts"] == 1
    assert data["stamp_s"] == 15.0 and data["counters"] == {"messages_handled": 34}
    assert data["dropped"] == {"bad_packets": 2} and data["refused"] == {"mavlink": {"refused": 3}}
