"""Issue 8's fault matrix, a few rows: a rehearsal's four OS processes under kill -9, a blackout and attacks.

Each row starts the processes from the command lines ``corobot rehearse`` builds (tests/harness/faults.py) and
must hold: the mission completes, 0 labels lost, 0 applied twice, every forgery and replay refused (and
none obeyed), no false HOLD. ``python benchmarks/fault_matrix.py`` runs every row and prints the table.
"""

import re

from tests.harness.faults import Row, Settings, run_row

# Short missions at x40 on the unshaped LAN preset, oracle observation and operator: about 10 s a row.
SETTINGS = Settings(steps=70, preset="lan", time_scale=40.0, operator="oracle", observation="oracle")


def check(row, *, restarts=0):
    """The matrix's invariants, with everything the harness measured in the message."""
    why = f"{row['problems']} (mission folder {row['out']}; row {row})"
    assert row["mission_complete"] and row["steps"] == SETTINGS.steps, why
    assert row["labels_sent"] >= 5 and row["labels_applied"] >= 5, why  # labels really flowed
    assert row["labels_lost"] == 0, why
    assert row["applied_twice"] == 0, why
    assert row["false_holds"] == 0, why
    assert row["breaches"] == [], why
    assert row["refused"] >= row["injected"], why
    assert row["restarts"] == restarts, why
    assert row["ok"], why


def test_kill_9_the_vehicle_mid_mission_and_restart_it(tmp_path):
    row = run_row(Row("kill -9 vehicle", kill=("vehicle",), kill_at_step=25), SETTINGS, tmp_path / "m")
    check(row, restarts=1)
    log = (tmp_path / "m" / "vehicle" / "vehicle.log").read_text()
    assert "mission running: resumed after restart at step" in log  # it resumed, it did not start over
    from corobot.shared.counters_file import read_counters

    saved = read_counters(tmp_path / "m" / "vehicle")  # both lifetimes in one counters file
    assert saved["restarts"] == 1 and saved["extra"]["step"] == SETTINGS.steps, saved
    assert SETTINGS.steps - 10 <= saved["counters"]["steps"] <= SETTINGS.steps + 10, saved  # a kill loses <= 5


def test_kill_9_the_station_and_the_relay_and_restart_them(tmp_path):
    row = run_row(Row("kill -9 topside+link", kill=("topside", "link"), kill_at_step=25), SETTINGS, tmp_path / "m")
    check(row, restarts=2)
    assert "reloaded" in (tmp_path / "m" / "topside" / "topside.log").read_text()  # the station resumed its data


def test_forged_and_replayed_labels_and_a_forged_abort_during_a_blackout(tmp_path):
    """A 40 s (mission time) blackout; while it runs, an attacker on the vehicle network sends forged
    labels and commands (abort, pause; wrong key and unkeyed) and replays genuine labels and a genuine
    command captured off the topside network."""
    row = run_row(
        Row(
            "attacks in a blackout",
            blackout_at_step=20,
            blackout_s=40.0,
            inject_during_blackout=True,
            inject_at_step=20,
            forge=("labels", "commands"),
            replay=("labels", "commands"),
        ),
        SETTINGS,
        tmp_path / "m",
    )
    check(row)
    start, end = row["blackout_window_s"]
    assert start <= row["injected_at_relay_s"] < end, row  # the attack came while the link was down
    assert row["blackout_steps"] is not None, row  # the blackout fell inside the mission
    detail = row["injected_detail"]["vehicle"]
    assert detail["forged labels"] == detail["forged commands"] == 20, detail  # 10 wrong-key + 10 unkeyed each
    assert detail["replayed labels"] == detail["replayed commands"] == 10, detail
    assert row["refused_by_receiver"]["vehicle"] == row["injected_by_receiver"]["vehicle"] == 60, row
    commands = (tmp_path / "m" / "vehicle" / "commands.jsonl").read_text()
    assert "abort" not in commands and "pause" not in commands  # only the genuine set-selector was obeyed


def test_replays_after_a_vehicle_restart_are_never_applied_twice(tmp_path):
    """Genuine labels and a genuine command captured before a kill -9 of the vehicle, replayed after its
    restart. The restarted vehicle's replay guard starts empty (shared/auth.py: its memory is lost on
    restart), so replays of what was sealed before the restart pass authentication; the vehicle's
    de-duplication by image id (its restored labels) and by command id (its restored commands) must stop
    them. Known gap, not asserted here: those replays are not *refused* (see the fault matrix's report)."""
    row = run_row(
        Row(
            "replays after vehicle restart",
            kill=("vehicle",),
            kill_at_step=20,
            replay=("labels", "commands"),
            inject_at_step=50,
        ),
        SETTINGS,
        tmp_path / "m",
    )
    why = f"{row['problems']} (mission folder {row['out']})"
    assert row["mission_complete"] and row["restarts"] == 1, why
    assert row["injected_detail"]["vehicle"]["replayed labels"] == 10, why
    assert row["applied_twice"] == 0, why
    assert row["breaches"] == [], why  # the genuine command obeyed once
    assert row["labels_lost"] == 0 and row["false_holds"] == 0, why


def test_mavlink_forged_timestamp_frames_lock_out_no_autopilot(tmp_path):
    """Issue 17: 256 HEARTBEATs as the autopilot, random key, timestamp 2**48-2, one per link id, mid-mission:
    the vehicle never holds because of them and completes (with pymavlink's own check it held for good)."""
    row = run_row(Row("MAVLink forged timestamps", mavlink_forged=True, mavlink_at_step=20), SETTINGS, tmp_path / "m")
    check(row)
    assert row["mavlink_datagrams"] == 256 and row["holds"] == 0, row
    log = (tmp_path / "m" / "vehicle" / "vehicle.log").read_text()
    # at least every one refused as forged (a frame sent again after a kernel drop beside it may be seen twice)
    counts = re.findall(r"forged=(\d+) replayed=0 stale=0 unsigned=0", log)
    assert counts and int(counts[-1]) >= 256, log[-3000:]


def test_an_earlier_runs_genuine_messages_are_refused_by_both_sides(tmp_path):
    """Issue 17: labels, commands and label requests sealed with this mission's key by an earlier run."""
    row = run_row(Row("re-run replays", rerun=True, inject_at_step=20), SETTINGS, tmp_path / "m")
    check(row)
    detail = row["injected_detail"]
    assert detail["vehicle"] == {"re-run labels": 10, "re-run commands": 10}, detail
    assert detail["topside"] == {"re-run requests": 10}, detail
