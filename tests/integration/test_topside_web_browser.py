"""The labelling page in a real headless Chromium: log in through the token link, click "Interesting", see it
reach poll.

Chromium comes from the distribution (``apt-get install -y chromium``; ``.ci/run``
installs it), driven by Playwright's Python package with
``executable_path`` -- never ``playwright install`` (no browser downloads).
Missing Chromium or Playwright is a failure saying how to install it, not a skip.
"""

from __future__ import annotations

import io
import os
import shutil
import time

import pytest
from PIL import Image

from corobot.shared.messages import LabelRequest
from corobot.topside.web import WebOperator

CHROMIUM = os.environ.get("COROBOT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _chromium() -> str:
    path = CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium")
    if not path:
        pytest.fail(
            f"Chromium not found at {CHROMIUM} or on PATH: install it with "
            f"`apt-get update && apt-get install -y chromium` (.ci/run does this), "
            f"or point COROBOT_CHROMIUM at a Chromium binary",
            pytrace=False,
        )
    return path


def _sync_playwright():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail(
            "the Python package playwright is missing: pip install -e '.[test]' "
            "(do not run `playwright install`; the test uses the system Chromium)",
            pytrace=False,
        )
    return sync_playwright


def _jpeg(colour) -> bytes:
    buf = io.BytesIO()
    img = Image.new("RGB", (32, 24), colour)
    for x in range(0, 32, 4):
        for y in range(24):
            img.putpixel((x, y), (255, 255, 255))
    img.save(buf, format="JPEG", quality=85)
    return buf.getvalue()


def test_click_interesting_in_chromium(tmp_path):
    chromium = _chromium()
    sync_playwright = _sync_playwright()
    images = tmp_path / "images"
    images.mkdir()
    with WebOperator(images, port=0, undo_grace_s=0) as op:
        for iid, colour, stamp in ((7, (30, 120, 200), 40.0), (8, (200, 90, 30), 55.0)):
            jpeg = _jpeg(colour)
            (images / f"{iid}.jpg").write_bytes(jpeg)
            op.ask(
                LabelRequest(
                    mission_id="browser",
                    image_id=iid,
                    stamp_s=stamp,
                    north_m=12.0 + iid,
                    east_m=-4.5,
                    cell_ix=iid,
                    cell_iy=3,
                    jpeg=jpeg,
                    selector="regret",
                    utility=0.0421,
                    rank_of=17,
                ),
                now=stamp,
            )
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True, timeout=10_000)
            try:
                context = browser.new_context(viewport={"width": 900, "height": 700})
                page = context.new_page()
                page.set_default_timeout(5_000)
                # without the token: refused, and the page says how to log in
                refused = page.goto(op.url)
                assert refused.status == 401 and "token" in page.content()
                # the link printed on the console: a cookie, then the page
                page.goto(op.login_url)
                assert page.url == op.url  # redirected; the token is no longer in the address bar
                cookies = {c["name"]: c for c in page.context.cookies()}
                login = cookies[op.cookie_name]
                assert login["httpOnly"] and login["sameSite"] == "Strict" and login["value"] == op.token
                assert page.evaluate("document.cookie") == ""  # HttpOnly: scripts cannot read it
                cards = page.locator(".card")
                cards.first.wait_for()
                assert cards.count() == 2
                assert cards.nth(0).get_attribute("data-image-id") == "8"  # newest first
                card = page.locator('.card[data-image-id="7"]')
                assert "regret: 0.0421 more interesting cells" in card.inner_text()
                assert "best of 17 candidates" in card.inner_text()
                # the thumbnail actually loaded
                page.wait_for_function(
                    "() => [...document.querySelectorAll('.card img')].every(i => i.complete && i.naturalWidth > 0)"
                )
                page.screenshot(path=str(tmp_path / "before.png"))
                shot = os.environ.get("COROBOT_WEB_SCREENSHOT")
                if shot:
                    page.screenshot(path=shot)
                card.get_by_role("button", name="Interesting (y)", exact=True).click()
                deadline = time.monotonic() + 5.0
                answers: list = []
                while not answers and time.monotonic() < deadline:
                    answers = op.poll(60.0)
                    time.sleep(0.02)
                assert answers == [(7, True)]
                # the page drops the card and lists the label among the recent ones
                page.locator('.card[data-image-id="7"]').wait_for(state="detached")
                assert "interesting" in page.locator("#recent").inner_text()
                assert cards.count() == 1
                # a page on another site, in the same logged-in browser, cannot label: its form posts
                # text/plain, from another origin, without the Strict cookie
                forged = context.new_page()
                forged.set_content(
                    f'<form method="POST" action="{op.url}api/label" enctype="text/plain">'
                    '<input name=\'{"image_id": 8, "interesting": true, "x": "\' value=\'"}\'>'
                    "</form>"
                )
                with forged.expect_response(lambda r: r.url.endswith("/api/label")) as answer:
                    forged.evaluate("document.forms[0].submit()")
                assert answer.value.status in (401, 403, 415)
                assert op.poll(61.0) == []
                assert page.locator('.card[data-image-id="8"]').count() == 1
            finally:
                browser.close()


class _Wall:
    """The undo grace's wall clock, advanced by the test: a label leaves its grace exactly when we say."""

    t = 100.0

    def __call__(self) -> float:
        return self.t


def _wait(predicate, what: str, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_console_keyboard_undo_map_and_waiting_in_chromium(tmp_path):
    """Label with y/n through a real station core, undo one with u (it never reaches the station, never is
    published), watch the track grow on the map, the waiting banner follow the oldest question, the link show
    the ack, a failed post's error clear on the next success, the end of the mission stop the asking, and the
    page fit a 390 px phone."""
    from corobot.shared.messages import Ack, Label, MissionState, MissionStatus, Telemetry
    from corobot.topside.config import StationConfig
    from corobot.topside.core import StationCore
    from corobot.topside.store import Store

    chromium = _chromium()
    sync_playwright = _sync_playwright()
    mission = "console"
    config = StationConfig(mission=mission, data_dir=str(tmp_path), operator="web", web_port=0, heartbeat_period_s=1e6)
    wall = _Wall()
    area = {"nx": 20, "ny": 20, "cell_size_m": 2.0, "origin_north_m": 0.0, "origin_east_m": 0.0}
    published: list = []
    op = WebOperator(tmp_path / "images", port=0, wall_clock=wall, area=area, brief="red crabs, not sand")
    assert op.undo_grace_s == 5.0

    def telemetry(t: float, north: float, east: float, state=MissionState.RUNNING) -> None:
        core.handle_message(
            Telemetry(
                mission_id=mission,
                stamp_s=t,
                north_m=north,
                east_m=east,
                depth_m=10.0,
                heading_rad=0.5,
                mission_step=int(t),
                reward_collected=0,
                reward_estimated=1.5,
                labels_known=0,
                queries_pending=2,
                queue_depth=0,
                state=state,
                autopilot_ok=True,
            ),
            t,
        )
        core.step(t)

    def labels_sent():
        return [(m.image_id, m.interesting) for m in published if isinstance(m, Label)]

    with op:
        core = StationCore(config, Store(tmp_path), op, published.append, now=0.0)
        telemetry(10.0, 4.0, 4.0)
        for iid, stamp, cell in ((1, 12.0, (2, 3)), (2, 14.0, (3, 3))):
            core.handle_message(
                LabelRequest(
                    mission_id=mission,
                    image_id=iid,
                    stamp_s=stamp,
                    north_m=2.0 * cell[0],
                    east_m=2.0 * cell[1],
                    cell_ix=cell[0],
                    cell_iy=cell[1],
                    jpeg=_jpeg((30 * iid, 120, 200)),
                    selector="regret",
                    utility=0.0,
                    rank_of=5,
                ),
                stamp,
            )
        telemetry(20.0, 6.0, 6.5)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True, timeout=10_000)
            try:
                page = browser.new_context(viewport={"width": 1200, "height": 900}).new_page()
                page.set_default_timeout(5_000)
                errors: list = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.goto(op.login_url)
                page.locator('.card[data-image-id="2"].selected').wait_for()  # newest first, selected
                assert page.locator(".card").count() == 2
                assert "red crabs, not sand" in page.locator("#brief").inner_text()
                assert "no label is expected to change the planned route" in page.locator(".card").first.inner_text()
                banner = page.locator("#waiting")
                assert banner.is_visible() and "waiting for you: 2 images wait" in banner.inner_text()
                assert "the oldest, image 1," in banner.inner_text()
                # the map: the survey area, both images, the track so far; then it grows as telemetry comes in
                assert page.locator("#map circle").count() == 2
                points = lambda: page.locator("#map polyline").get_attribute("points").split()  # noqa: E731
                assert len(points()) == 2
                telemetry(30.0, 9.0, 8.0)
                page.wait_for_function(
                    "() => document.querySelector('#map polyline').getAttribute('points')"
                    ".trim().split(/\\s+/).length === 3"
                )
                assert points()[-1] == "8.00,-9.00"  # east, -north: north is up
                # native pixels, scaled by a whole number, crisp
                img = page.locator('.card[data-image-id="2"] img')
                style = img.evaluate("i => getComputedStyle(i).imageRendering")
                width, natural = img.evaluate("i => [i.width, i.naturalWidth]")
                assert style == "pixelated" and natural == 32 and width % natural == 0 and width >= 4 * natural
                page.keyboard.press("z")
                assert page.locator("#zoom").is_visible()
                page.wait_for_function(
                    "() => document.getElementById('zoom-caption').textContent.includes('32 × 24 px, each pixel shown')"
                )
                page.keyboard.press("Escape")
                assert page.locator("#zoom").is_hidden()

                # y on image 2, then n on image 1 (the selection moves on), then u takes back the last one
                page.keyboard.press("y")
                page.locator('.card[data-image-id="2"][data-status="held"]').wait_for()
                page.locator('.card[data-image-id="1"].selected').wait_for()
                page.keyboard.press("n")
                page.locator('.card[data-image-id="1"][data-status="held"]').wait_for()
                assert "goes to the vehicle in 5 s" in page.locator('.card[data-image-id="1"]').inner_text()
                page.keyboard.press("u")
                page.locator('.card[data-image-id="1"][data-status="waiting"]').wait_for()
                # the grace passes: only image 2's label reaches the station, is stored and published
                core.step(31.0)
                assert labels_sent() == [] and core.labels == {}
                wall.t += 5.0
                core.step(32.0)
                wall.t += 60.0
                core.step(33.0)
                assert labels_sent() == [(2, True)]
                assert sorted(core.labels) == [2] and core.awaiting_operator == [1]
                page.locator('.card[data-image-id="2"]').wait_for(state="detached")
                page.locator('#recent li[data-image-id="2"][data-status="sent"]').wait_for()
                assert page.locator('#recent li[data-image-id="1"]').count() == 0
                assert "image 1" in banner.inner_text()
                assert page.locator("#map circle.interesting").count() == 1
                # the vehicle acknowledges: the link and the history say so
                core.handle_message(Ack(mission_id=mission, acked_type="Label", acked_id=2, stamp_s=34.0), 34.0)
                core.step(34.0)
                page.locator('#recent li[data-image-id="2"][data-status="acked"]').wait_for()
                page.wait_for_function(
                    "() => document.getElementById('link').innerText.includes('1 labels sent, 1 acknowledged')"
                )

                # a post that fails on the way says so; the next one that succeeds clears it
                page.route("**/api/label", lambda route: route.abort())
                page.keyboard.press("n")
                page.locator("#message").wait_for(state="visible")
                assert "not sent" in page.locator("#message").inner_text()
                page.unroute("**/api/label")
                page.keyboard.press("n")
                page.locator('.card[data-image-id="1"][data-status="held"]').wait_for()
                page.locator("#message").wait_for(state="hidden")
                wall.t += 5.0
                core.step(40.0)
                assert labels_sent() == [(2, True), (1, False)]

                # the end of the mission: no more asking
                core.handle_message(
                    MissionStatus(
                        mission_id=mission, stamp_s=50.0, state=MissionState.DONE, step=50, detail="all steps done"
                    ),
                    50.0,
                )
                core.step(50.0)
                page.locator("#ended").wait_for(state="visible")
                assert "The mission is done" in page.locator("#ended").inner_text()
                assert banner.is_hidden()

                # a phone: nothing runs off the side
                page.set_viewport_size({"width": 390, "height": 844})
                page.wait_for_timeout(200)
                assert page.evaluate("document.documentElement.scrollWidth") <= 390
                for sel in ("#map", "#recent", "#mission", "#link"):
                    box = page.locator(sel).bounding_box()
                    assert box["x"] >= 0 and box["x"] + box["width"] <= 390, sel
                # no script error and no CSP violation all along (the aborted post is the one error expected)
                assert [e for e in errors if "ERR_FAILED" not in e] == [], errors
            finally:
                browser.close()
        core.close()


def test_the_console_states_one_truth_and_fits_a_desk_and_a_phone_in_chromium(tmp_path):
    """Issue 19: one "waiting" count everywhere (and the vehicle's own count named apart), images taken at one
    cell drawn apart, numbers with their units, axes in metres, banners that stay while the cards scroll, and
    at 1280x800 and on a 390x844 phone the waiting banner, the first card's buttons and the link state on
    the first screen (no keyboard help on the phone)."""
    from corobot.shared.messages import MissionState, Telemetry

    chromium = _chromium()
    sync_playwright = _sync_playwright()
    area = {"nx": 50, "ny": 50, "cell_size_m": 2.0, "origin_north_m": 0.0, "origin_east_m": 0.0}
    op = WebOperator(tmp_path / "images", port=0, area=area, brief="coral patches and anything man-made")
    with op:
        cells = [(10, 10), (10, 10), (10, 10), (30, 12), (31, 40), (5, 44), (44, 3), (20, 20)]
        for iid, (ix, iy) in enumerate(cells, start=1):
            op.ask(
                LabelRequest(
                    mission_id="m",
                    image_id=iid,
                    stamp_s=10.0 * iid,
                    north_m=2.0 * ix,
                    east_m=2.0 * iy,
                    cell_ix=ix,
                    cell_iy=iy,
                    jpeg=_jpeg((20 * iid, 120, 200)),
                    selector="regret",
                    utility=0.05,
                    rank_of=9,
                ),
                now=10.0 * iid,
            )
        # the vehicle counts 5 open requests (some still on the link): another quantity than the 8 waiting here
        op.observe(
            Telemetry(
                mission_id="m",
                stamp_s=90.0,
                north_m=40.0,
                east_m=40.0,
                depth_m=12.0,
                heading_rad=0.3,
                mission_step=45,
                reward_collected=2,
                reward_estimated=183.3,
                labels_known=3,
                queries_pending=5,
                queue_depth=1,
                state=MissionState.RUNNING,
                autopilot_ok=True,
            ),
            90.0,
        )
        # the station's trust in the link, as its loop leaves it (Edge.trust): 3 compact envelopes before any
        # vehicle hello, refused as another run's
        from corobot.shared import auth
        from corobot.shared.secure_port import Edge

        edge = Edge(bytes(range(32)), "station", run_path=tmp_path / "run.json")
        for _ in range(3):
            edge.open("k", auth.seal(bytes(32), auth.Sender.VEHICLE, 5, b"x"))
        op.link_trust = edge.trust()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True, timeout=10_000)
            try:
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.set_default_timeout(5_000)
                page.goto(op.login_url)
                page.locator(".card.selected").wait_for()
                waiting_cards = page.locator('.card[data-status="waiting"]').count()
                assert waiting_cards == len(cells)
                # one count: banner, list heading, header status and mission panel all say the cards' number
                assert f"{waiting_cards} images wait for a label" in page.locator("#waiting").inner_text()
                assert f"({waiting_cards} waiting)" in page.locator("#question-count").inner_text()
                assert f"{waiting_cards} waiting" in page.locator("#status").inner_text()
                mission = page.locator("#mission").inner_text()
                assert f"{waiting_cards} images at this station" in mission
                assert "5 label requests without a label, as the vehicle counted" in mission
                # every number with its unit and meaning
                assert "expects 183.3 interesting cells among all it has seen" in mission
                assert "1 message on the vehicle, waiting for airtime" in mission
                link = page.locator("#link").inner_text()
                assert "waiting for the vehicle's first heartbeat" in link and "refused 3 (other-run 3)" in link
                assert edge.trust()["run"] in link
                # three images at one cell: three dots at three places, each one visible
                dots = page.locator("#map circle")
                assert dots.count() == len(cells)
                spots = {
                    tuple(round(float(dots.nth(i).get_attribute(a)), 2) for a in ("cx", "cy"))
                    for i in range(dots.count())
                }
                assert len(spots) == len(cells)
                # the map's axes, in metres
                axis = page.locator("#map text.axis").all_text_contents()
                assert "east (m)" in axis and "north (m)" in axis and "0" in axis and any(t == "80" for t in axis)
                # the first screen at 1280 x 800: the waiting banner, the selected image's buttons, the link
                for sel in ("#waiting", ".card.selected .buttons", "#linkline", ".card.selected img"):
                    box = page.locator(sel).bounding_box()
                    assert box is not None and box["y"] >= 0 and box["y"] + box["height"] <= 800, (sel, box)
                # move to the last card: the page scrolls, the banners stay in view
                for _ in range(len(cells)):
                    page.keyboard.press("ArrowRight")
                page.locator('.card[data-image-id="1"].selected').wait_for()
                page.wait_for_timeout(300)
                assert page.evaluate("scrollY") > 0
                for sel in ("#waiting", "#linkline", ".card.selected .buttons"):
                    box = page.locator(sel).bounding_box()
                    assert box["y"] >= -1 and box["y"] + box["height"] <= 800, (sel, box)
                banner = page.locator("#banners").bounding_box()
                buttons = page.locator(".card.selected .buttons").bounding_box()
                assert buttons["y"] >= banner["y"] + banner["height"] - 1  # not hidden under the banners
                page.context.close()

                # a phone: the first card's buttons on the first screen, and no keyboard help
                phone = browser.new_context(
                    viewport={"width": 390, "height": 844}, is_mobile=True, has_touch=True
                ).new_page()
                phone.set_default_timeout(5_000)
                phone.goto(op.login_url)
                phone.locator(".card.selected").wait_for()
                phone.wait_for_function(
                    "() => [...document.images].every(i => !i.src || (i.complete && i.naturalWidth))"
                )
                first = phone.locator("#cards .card").first
                for sel in (".buttons button.yes", ".buttons button.no"):
                    box = first.locator(sel).bounding_box()
                    assert box["y"] >= 0 and box["y"] + box["height"] <= 844, (sel, box)
                for sel in ("#waiting", "#linkline"):
                    box = phone.locator(sel).bounding_box()
                    assert box["y"] + box["height"] <= 844, sel
                assert phone.locator(".keyhelp").is_hidden()
                assert phone.evaluate("document.documentElement.scrollWidth") <= 390
            finally:
                browser.close()
