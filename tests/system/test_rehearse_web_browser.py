"""A web rehearsal as a person sits through it: a browser bot at the console (system Chromium via
Playwright, sim/rehearsal/browser_bot.py) answers images until rehearse exits, and the page is left
showing the end of the mission. The 10-run figure is benchmarks/bench_web_rehearsal_end.py's."""

import json

import pytest

from corobot.sim.rehearsal import browser_bot


def test_a_person_labelling_at_the_console_over_iridium_is_what_the_summary_reports(tmp_path):
    """Over Iridium (SBD at x4: seconds of latency each way) a person's labels reach the vehicle, the
    summary's verdict is what the station saw, and the page ends showing the ended banner ("done" is still
    on its way when the vehicle would exit). 60 steps: a label's round trip is about 100 s of mission time
    here (the 24 steps of before ended before the first one). The oracle observation keeps the vehicle cheap."""
    if not browser_bot.chromium_path():
        pytest.fail(
            "Chromium not found: apt-get update && apt-get install -y chromium (.ci/run does this), or "
            "point COROBOT_CHROMIUM at a Chromium binary",
            pytrace=False,
        )
    out = tmp_path / "mission"
    o = browser_bot.run(
        out,
        ["--steps", "60", "--preset", "iridium-sbd", "--time-scale", "4", "--observation", "oracle", "--no-record"],
        think_s=0.5,
        timeout_s=400,
    )
    text = "\n".join(o.output)
    assert o.returncode == 0, text
    assert o.ended_shown and "The mission is done (step 60" in o.ended_text, (o.ended_text, text)
    assert o.labels_clicked >= 1, text
    # the summary's verdict is what the station saw: a login, and labels, one of them applied onboard
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_sent_topside"] >= 1 and summary["labels_applied_onboard"] >= 1, summary
    visits = json.loads((out / "topside" / "console-visits.json").read_text())
    assert visits["logins"] == 1 and visits["labels_given"] >= summary["labels_sent_topside"]
    assert visits["state_requests"] >= 5
