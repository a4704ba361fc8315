"""A web rehearsal as a person sits through it: a browser bot at the console (system Chromium via
Playwright, sim/rehearsal/browser_bot.py) answers images until rehearse exits, and the page is left
showing the end of the mission. The 10-run figure is benchmarks/bench_web_rehearsal_end.py's."""

import json

import pytest

from corobot.sim.rehearsal import browser_bot

pytestmark = pytest.mark.system


def test_a_web_rehearsal_driven_to_its_end_shows_the_ended_banner(tmp_path):
    if not browser_bot.chromium_path():
        pytest.fail(
            "Chromium not found: apt-get update && apt-get install -y chromium (.ci/run does this), or "
            "point COROBOT_CHROMIUM at a Chromium binary",
            pytrace=False,
        )
    out = tmp_path / "mission"
    # seconds of latency (Iridium SBD at x4: about 2 s wall each way): "done" is still on its way when the
    # vehicle would exit; the oracle observation keeps the vehicle cheap. Over Iridium no label flows in 24
    # steps: the station's answer to the vehicle's hello rides a heartbeat, which the link paces to 2 % of
    # the transmitter (one per ~400 s at Iridium), so the run is learned too late (a known defect, in the
    # issue's note); the labelling itself is the next test's, over whoi-psk5
    o = browser_bot.run(
        out,
        ["--steps", "24", "--preset", "iridium-sbd", "--time-scale", "4", "--observation", "oracle", "--no-record"],
        think_s=0.5,
        timeout_s=400,
    )
    text = "\n".join(o.output)
    assert o.returncode == 0, text
    assert o.ended_shown, (o.ended_text, text)
    assert "The mission is done (step 24" in o.ended_text


def test_a_person_labelling_at_the_console_is_what_the_summary_reports(tmp_path):
    if not browser_bot.chromium_path():
        pytest.fail(
            "Chromium not found: apt-get update && apt-get install -y chromium (.ci/run does this)", pytrace=False
        )
    out = tmp_path / "mission"
    o = browser_bot.run(
        out,
        ["--steps", "24", "--preset", "whoi-psk5", "--time-scale", "4", "--observation", "oracle", "--no-record"],
        think_s=0.5,
        timeout_s=400,
    )
    text = "\n".join(o.output)
    assert o.returncode == 0, text
    assert o.ended_shown and "The mission is done (step 24" in o.ended_text, (o.ended_text, text)
    assert o.labels_clicked >= 1, text
    # the summary's verdict is what the station saw: a login, and labels
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_sent_topside"] >= 1
    visits = json.loads((out / "topside" / "console-visits.json").read_text())
    assert visits["logins"] == 1 and visits["labels_given"] >= summary["labels_sent_topside"]
    assert visits["state_requests"] >= 5
