"""The console's "More detail" in a real headless Chromium: the cost line, the click, the refined picture."""

from __future__ import annotations

import time

import numpy as np
from test_topside_web_browser import CHROMIUM_ARGS, _chromium, _sync_playwright

from corobot.shared.imagelayers import compose
from corobot.shared.messages import LabelRequest, Refinement
from corobot.topside.web import WebOperator
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement


def test_more_detail_button_in_chromium(tmp_path):
    chromium, sync_playwright = _chromium(), _sync_playwright()
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(1)
    rgb = np.clip(rng.normal(120, 40, (96, 96, 3)), 0, 255).astype(np.uint8)
    base = fit_best_thumbnail(rgb, max_bytes=300)
    (images / "4.jpg").write_bytes(base.data)
    with WebOperator(images, port=0, undo_grace_s=0) as op:
        op.link_up_bps, op.link_preset = 80.0, "whoi-fsk0"
        op.ask(
            LabelRequest(
                mission_id="browser",
                image_id=4,
                stamp_s=10.0,
                north_m=1.0,
                east_m=2.0,
                cell_ix=1,
                cell_iy=2,
                jpeg=base.data,
                selector="regret",
            ),
            now=10.0,
        )
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS, headless=True, timeout=10_000)
            try:
                page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
                page.set_default_timeout(5_000)
                page.goto(op.login_url)
                card = page.locator('.card[data-image-id="4"]')
                card.wait_for()
                text = card.locator(".cost").inner_text()
                assert f"{len(base.data)} B received" in text and "up to 1000 B" in text
                assert "100 s of link time on whoi-fsk0" in text  # 1000 B * 8 / 80 bps
                page.wait_for_function("() => document.querySelector('.card img').naturalWidth > 0")
                card.get_by_role("button", name="More detail").click()
                deadline = time.monotonic() + 5.0
                wanted: list = []
                while not wanted and time.monotonic() < deadline:
                    wanted = op.detail_wanted()
                    time.sleep(0.02)
                assert wanted == [4]
                page.wait_for_function("() => document.querySelector('.card .cost').textContent.includes('asked')")
                # the station applies the layer (as StationCore does: files, then observe)
                layer = fit_refinement(rgb, [base.data], max_bytes=1000)
                (images / "4.layer1.bin").write_bytes(layer.data)
                from PIL import Image

                Image.fromarray(compose(base.data, [layer.data])).save(images / "4.view.png")
                op.observe(
                    Refinement(
                        mission_id="browser",
                        image_id=4,
                        layer=1,
                        stamp_s=20.0,
                        width_px=layer.width_px,
                        height_px=layer.height_px,
                        layer_data=layer.data,
                    ),
                    20.0,
                )
                page.wait_for_function(
                    "() => document.querySelector('.card img').getAttribute('src')"
                    ".endsWith('?v=1') && document.querySelector('.card img').naturalWidth == "
                    f"{layer.width_px}"
                )
                assert "1 refinement" in card.locator(".cost").inner_text()
            finally:
                browser.close()
