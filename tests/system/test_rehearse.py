"""`corobot rehearse` as a user runs it: four OS processes over Zenoh and MAVLink, stopped cleanly."""

import json
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.system


def rehearse(out, *extra, timeout=240):
    return subprocess.run([sys.executable, "-m", "corobot", "rehearse", "--out", str(out), "--no-progress",
                           *extra], capture_output=True, text=True, timeout=timeout)


def test_short_mission_with_an_oracle_bot(tmp_path):
    out = tmp_path / "mission"
    result = rehearse(out, "--steps", "40", "--preset", "whoi-psk5", "--time-scale", "20", "--operator", "oracle")
    assert result.returncode == 0, result.stdout + result.stderr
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


def test_ctrl_c_stops_every_process_and_keeps_what_was_received(tmp_path):
    out = tmp_path / "mission"
    proc = subprocess.Popen([sys.executable, "-m", "corobot", "rehearse", "--out", str(out), "--no-progress",
                             "--steps", "2000", "--preset", "lan", "--time-scale", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    labels = out / "vehicle" / "labels.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (labels.exists() and labels.read_text().count("\n") >= 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_applied_onboard"] >= 3
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    assert (out / "topside" / "labels.jsonl").exists()
