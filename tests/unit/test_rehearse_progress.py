"""rehearse's pure parts: the progress it shows, the duration it promises, its verdict on the operator,
and when it lets the station stop (sim/rehearsal/rehearse.py)."""

import argparse
import json
import threading
import time

from corobot.shared.messages import MissionStatus, Telemetry
from corobot.sim.rehearsal import rehearse
from corobot.sim.rehearsal.rehearse import (
    MissionProgress,
    describe_duration,
    nobody_labelled,
    operator_verdict,
    resolve_time_scale,
    station_has_the_end,
)


def telemetry(stamp_s, step, state):
    return Telemetry(
        mission_id="m",
        stamp_s=stamp_s,
        north_m=0.0,
        east_m=0.0,
        depth_m=0.0,
        heading_rad=0.0,
        mission_step=step,
        reward_collected=0,
        reward_estimated=0.0,
        labels_known=0,
        queries_pending=0,
        queue_depth=0,
        state=state,
        autopilot_ok=True,
    )


def status(stamp_s, step, state, detail=""):
    return MissionStatus(mission_id="m", stamp_s=stamp_s, state=state, step=step, detail=detail)


def test_progress_reads_the_state_from_telemetry_when_no_status_arrived():
    p = MissionProgress()
    assert p.state == "starting"  # nothing heard: not the vehicle's "idle"
    p.update(telemetry(10.0, 5, "running"))  # the first MissionStatus ("running") was sent before we listened
    assert (p.step, p.state) == (5, "running")


def test_the_newest_report_wins_whatever_its_kind():
    p = MissionProgress()
    p.update(status(20.0, 9, "paused", "paused by operator"))
    p.update(telemetry(15.0, 8, "running"))  # older than the status: arrives late, must not override it
    assert (p.step, p.state, p.detail) == (9, "paused", "paused by operator")
    p.update(telemetry(25.0, 9, "running"))
    assert p.state == "running"


def test_a_web_operator_gets_a_person_s_time_scale_and_is_told_so():
    args = argparse.Namespace(time_scale=None)
    note = resolve_time_scale(args, ("web",))
    assert args.time_scale == rehearse.WEB_TIME_SCALE <= 4 and "person" in note
    args = argparse.Namespace(time_scale=None)
    assert resolve_time_scale(args, ("oracle",)) and args.time_scale == rehearse.BOT_TIME_SCALE
    args = argparse.Namespace(time_scale=7.0)
    assert resolve_time_scale(args, ("web",)) == "" and args.time_scale == 7.0  # the user's choice stands


def test_the_promised_duration_counts_start_up_and_stop():
    # 150 steps of 2 s at x20 is 15 s of mission; measured runs took 25-34 s in all (issue 19)
    text = describe_duration(150, 2.0, 20.0)
    total = 15 + rehearse.STARTUP_WALL_S + rehearse.ENDING_WALL_S
    assert 25 <= total <= 40 and text.startswith(f"x20 (about {total:.0f} s: 15 s of mission")
    assert "about 2.8 min: 2.5 min of mission" in describe_duration(150, 2.0, 2.0, "why")  # 150 s + 20 s


def test_the_verdict_on_a_web_operator_says_what_the_console_saw():
    none = {"labels_sent_topside": 0, "requests_sent_by_vehicle": 2, "requests_received_topside": 2}
    assert "nobody logged in" in nobody_labelled(none, "web", None)
    seen = {"logins": 2, "first_login_utc": "2026-12-20T14:00:00"}
    line = nobody_labelled(none, "web", seen)
    assert "a browser logged in to the labelling page 2 time(s)" in line and "nobody logged in" not in line
    some = {"labels_sent_topside": 3, "requests_received_topside": 4, "requests_sent_by_vehicle": 4}
    assert operator_verdict(some, "web", seen) == (
        "operator web: 3 label(s) sent for 4 label request(s) received topside; 2 login(s) to the labelling page"
    )
    assert "the noisy+slow bot answered nothing" in operator_verdict(none, "noisy+slow")


def test_the_station_has_the_end_only_once_its_record_says_done_or_aborted(tmp_path):
    assert not station_has_the_end(tmp_path)
    path = tmp_path / "telemetry.jsonl"
    path.write_text(
        json.dumps({"type": "MissionStatus", "state": "running"})
        + "\n"
        + json.dumps({"type": "Telemetry", "state": "done"})
        + "\n{torn"
    )
    assert not station_has_the_end(tmp_path)  # telemetry's state is not the final status
    with path.open("a") as f:
        f.write("\n" + json.dumps({"type": "MissionStatus", "state": "done"}) + "\n")
    assert station_has_the_end(tmp_path)


def test_the_login_link_is_printed_as_soon_as_the_station_writes_it(tmp_path, capsys):
    out = tmp_path / "topside.out"
    stop = threading.Event()
    watcher = rehearse.ConsoleLinkWatcher(out, stop, period_s=0.02)  # before the file even exists
    time.sleep(0.1)
    out.write_text("WARNING web operator: to label images, open http://127.0.0.1:5/?token=abcdefghijklmnopq\n")
    deadline = time.monotonic() + 5
    while watcher.url is None and time.monotonic() < deadline:
        time.sleep(0.02)
    watcher.close()
    assert watcher.url == "http://127.0.0.1:5/?token=abcdefghijklmnopq"
    assert capsys.readouterr().out == f"operator console: {watcher.url}\n"
