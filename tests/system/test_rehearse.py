"""`corobot rehearse` as a user runs it: four OS processes over Zenoh and MAVLink, stopped cleanly."""

import json
import signal
import subprocess
import time

import pytest

from tests.harness.rehearsal import rehearse_argv


def rehearse(out, *extra, timeout=240):
    return subprocess.run(
        rehearse_argv(out, no_progress=True, extra=extra),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_short_mission_with_an_oracle_bot(tmp_path):
    """The paper's setting end to end: the oracle observation model (the default, learned, has its own test)."""
    out = tmp_path / "mission"
    result = rehearse(
        out,
        "--steps",
        "40",
        "--preset",
        "whoi-psk5",
        "--time-scale",
        "20",
        "--operator",
        "oracle",
        "--observation",
        "oracle",
    )
    assert result.returncode == 0, result.stdout + result.stderr
    (vehicle_line,) = [line for line in (out / "commands.txt").read_text().splitlines() if " vehicle " in line]
    assert f"--observation oracle --world {out / 'world.npz'}" in vehicle_line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 40
    assert summary["requests_received_topside"] >= 1  # requests went up through the link ...
    assert summary["labels_applied_onboard"] >= 1  # ... and labels came back down
    assert summary["labels_matching_truth"] == summary["labels_applied_onboard"]  # an oracle never errs
    assert summary["interesting_cells_visited"] > 0
    up = summary["link"]["directions"]["up"]
    assert up["delivered"]["bytes"] > 0 and summary["link"]["directions"]["down"]["delivered"]["bytes"] > 0
    assert all(code == 0 for code in summary["exit_codes"].values())
    assert (out / "path.png").stat().st_size > 0
    assert "rehearsal summary" in result.stdout
    rt = summary["label_round_trip"]  # request sent -> label applied onboard, from the two stores
    assert rt["n"] == summary["labels_applied_onboard"] and 0 < rt["median_s"] <= rt["max_s"]
    assert f"median {rt['median_s']:.1f} s, max {rt['max_s']:.1f} s" in result.stdout
    assert (out / "vehicle" / "mission.mcap").exists() and (out / "topside" / "mission.mcap").exists()
    # every process left its counters file (shared/counters_file.py), and the report read them
    from corobot.sim.rehearsal.report import process_counters

    counters = process_counters(out)
    assert sorted(counters) == ["link", "sim", "topside", "vehicle"], counters
    assert all(c["mission"] == "demo" and c["restarts"] == 0 for c in counters.values()), counters
    assert counters["vehicle"]["counters"]["steps"] == 40
    assert counters["vehicle"]["counters"]["labels"] == summary["labels_applied_onboard"]
    assert counters["topside"]["counters"]["labels_sent"] == summary["labels_sent_topside"]
    assert counters["link"]["counters"]["directions"] == summary["link"]["directions"]
    assert summary["refused_and_dropped"]["vehicle"] == {"refused": 0, "dropped": 0, "restarts": 0}
    assert "refused / dropped (counters.json): vehicle 0/0, topside 0/0" in result.stdout


def test_a_log_gets_a_few_progress_lines_not_a_redrawn_bar(tmp_path):
    out = tmp_path / "mission"
    result = subprocess.run(
        rehearse_argv(out, steps=20, preset="lan", time_scale=20, observation="oracle", no_record=True),
        capture_output=True,
        text=True,
        timeout=240,
    )  # stderr is a pipe, not a terminal
    assert result.returncode == 0, result.stdout + result.stderr
    assert "\r" not in result.stderr
    progress = [line for line in result.stderr.splitlines() if line.startswith("mission: step")]
    assert 2 <= len(progress) <= 8 and progress[-1] == "mission: step 20/20 (done)", result.stderr
    assert not list(out.glob("*/mission*.mcap"))  # --no-record reached both sides


def test_the_web_operator_s_login_link_is_printed_and_the_operator_flags_reach_the_topside(tmp_path):
    out = tmp_path / "mission"
    result = rehearse(
        out,
        "--steps",
        "10",
        "--preset",
        "lan",
        "--time-scale",
        "20",
        "--observation",
        "oracle",
        "--operator",
        "web",
        "--web-port",
        "0",
        "--epsilon",
        "0.3",
        "--delay-s",
        "4",
        "--brief",
        "red crabs",
    )
    assert result.returncode == 0, result.stdout + result.stderr  # nobody labelled: reported, not an error
    import re

    url = re.search(r"^operator console: (http://127\.0\.0\.1:(\d+)/\?token=\S+)$", result.stdout, re.M)
    assert url and url.group(2) != "0", result.stdout
    assert url.group(1) in (out / "topside.out").read_text()  # the very link the station printed
    (topside_line,) = [line for line in (out / "commands.txt").read_text().splitlines() if " topside " in line]
    assert "--epsilon 0.3" in topside_line and "--delay-s 4.0" in topside_line and "--web-port 0" in topside_line
    assert "--brief 'red crabs'" in topside_line
    assert "nobody labelled" in result.stdout


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--operator", "manual"], "corobot rehearse: error: operator: manual needs a terminal"),
        (["--epsilon", "1.5"], "--epsilon: must be a probability in [0, 1]"),
        (["--config", "nowhere.toml"], "corobot rehearse: error: config: nowhere.toml is not a file"),
    ],
)
def test_what_a_rehearsal_cannot_do_is_refused_in_one_line_before_anything_starts(tmp_path, flags, message):
    out = tmp_path / "mission"
    result = subprocess.run(
        rehearse_argv(out, extra=flags),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 or "usage:" in result.stderr
    assert not out.exists()


def test_the_report_names_superseded_heartbeats_and_times_each_label_s_round_trip():
    from corobot.sim.rehearsal.report import label_round_trips_s, queue_losses

    requests = [
        {"image_id": 1, "stamp_s": 10.0},
        {"image_id": 2, "stamp_s": 20.0},
        {"image_id": 2, "stamp_s": 50.0},
        {"image_id": 3, "stamp_s": 70.0},
    ]
    labels = [{"image_id": 1, "applied_s": 14.0}, {"image_id": 2, "applied_s": 53.0}]  # 2 was asked again at 50
    assert label_round_trips_s(requests, labels) == [4.0, 3.0]  # 3 never came back: no round trip
    direction = {
        "expired_by_class": {
            "heartbeat": {"overflow": 268},
            "telemetry": {"overflow": 2, "ttl": 1},
            "label": {"overflow": 3, "retries": 1},
        }
    }
    superseded, lost = queue_losses(direction)
    assert superseded == {"heartbeat": 268, "telemetry": 2}  # newest-first queues: replaced by a newer one
    assert lost == {"telemetry ttl": 1, "label overflow": 3, "label retries": 1}  # FIFO overflow is a loss


def test_ctrl_c_stops_every_process_and_keeps_what_was_received(tmp_path):
    out = tmp_path / "mission"
    proc = subprocess.Popen(
        rehearse_argv(out, no_progress=True, steps=2000, preset="lan", time_scale=20),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    labels = out / "vehicle" / "labels.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (labels.exists() and labels.read_text().count("\n") >= 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_applied_onboard"] >= 3
    failed = {name: code for name, code in summary["exit_codes"].items() if code != 0}
    # a process killed for not stopping wrote its threads' stacks to its console file first (stop_all)
    assert not failed, {name: (code, (out / f"{name}.out").read_text()[-6000:]) for name, code in failed.items()}
    assert (out / "topside" / "labels.jsonl").exists()
    from mcap.reader import make_reader

    for side in ("vehicle", "topside"):  # both records closed cleanly on SIGINT: summary and footer written
        with open(out / side / "mission.mcap", "rb") as f:
            summary_section = make_reader(f).get_summary()
        assert summary_section is not None and summary_section.statistics.message_count > 0, side


def test_garbage_on_every_key_stops_no_process(tmp_path):
    """While a mission runs, bad bytes are thrown at every key on both networks; nobody dies, labels still flow."""
    import re
    import threading

    import zenoh

    from corobot.shared import topics
    from corobot.shared.zenoh_config import session_json5

    out = tmp_path / "mission"
    proc = subprocess.Popen(
        rehearse_argv(out, no_progress=True, steps=60, preset="lan", time_scale=20),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    commands_file = out / "commands.txt"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not commands_file.exists():
        time.sleep(0.1)
    text = commands_file.read_text()
    vehicle_net = re.search(r"vehicle .*--listen (\S+)", text).group(1)
    topside_net = re.search(r"topside .*--listen (\S+)", text).group(1)
    kinds = ["label_request", "label", "ack", "telemetry", "heartbeat", "status", "command"]
    keys = [
        f"corobot/demo/{side}/{hop}/{kind}"
        for side in ("vehicle", "topside")
        for hop in ("in", "out")
        for kind in kinds
    ] + [topics.onboard_camera_image("demo"), topics.onboard_camera_request("demo"), topics.link_stats("demo")]
    garbage = [b"", b"\x00", b"\xff" * 300, b"\x93\x01\x02\x03", b"\x92\x01\x02", bytes(range(256)) * 4]
    stop = threading.Event()

    def spam(endpoint):
        session = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[endpoint])))
        try:
            while not stop.is_set():
                for key in keys:
                    for blob in garbage:
                        session.put(key, blob)
                stop.wait(0.05)
        finally:
            session.close()

    threads = [threading.Thread(target=spam, args=(ep,), daemon=True) for ep in (vehicle_net, topside_net)]
    for t in threads:
        t.start()
    try:
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=10)
    assert proc.returncode == 0, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 60 and summary["labels_applied_onboard"] >= 10
    assert all(code == 0 for code in summary["exit_codes"].values())
    # the relay saw the garbage: its key filter drops what does not verify before airtime (rehearse gives it the
    # key), its gates what is not a message
    link = summary["link"]
    assert sum(side["total"] for side in link["rejected"].values()) + sum(link.get("filtered", {}).values()) > 0
