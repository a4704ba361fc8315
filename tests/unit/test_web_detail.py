"""The console's "more detail": the button's endpoint, what an image cost and what more would cost, the refined view."""

from __future__ import annotations

import numpy as np
import pytest
from test_topside_web import MISSION, get, get_json, make_request, post

from corobot.shared.messages import DetailRequest, Refinement
from corobot.topside.config import StationConfig
from corobot.topside.core import StationCore
from corobot.topside.operators import build_operator
from corobot.topside.store import Store
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement


def image(px=96):
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:px, 0:px]
    stripes = 0.5 + 0.5 * np.sin(xx / 2.5 + yy / 7.0)
    return np.clip(np.array([180, 150, 90]) * stripes[..., None] + rng.normal(0, 10, (px, px, 3)), 0, 255).astype(
        np.uint8
    )


def test_more_detail_from_the_page_to_the_vehicle_and_back(tmp_path):
    config = StationConfig(
        mission=MISSION,
        data_dir=str(tmp_path / "data"),
        operator="web",
        web_port=0,
        refinement_bytes=800,
        heartbeat_period_s=1000.0,
    )
    published: list = []
    op = build_operator(config.operator_spec())
    op.refinement_bytes = config.refinement_bytes
    rgb = image()
    base = fit_best_thumbnail(rgb, max_bytes=300)
    with op:
        core = StationCore(config, Store(config.data_dir), op, published.append, now=0.0)
        core.handle_message(make_request(1, 1.0, base.data), 1.0)
        [p] = get_json(op, "/api/state")["pending"]
        assert (p["bytes"], p["layers"], p["more_bytes"], p["more_airtime_s"]) == (len(base.data), 0, 800, None)
        op.link_up_bps, op.link_preset = 80.0, "whoi-fsk0"  # what the relay's stats say
        [p] = get_json(op, "/api/state")["pending"]
        assert p["more_airtime_s"] == pytest.approx(800 * 8 / 80.0) and p["link_preset"] == "whoi-fsk0"

        assert post(op, {"image_id": 1}, "/api/detail") == (200, {"ok": True, "image_id": 1, "layer": 1})
        assert post(op, {"image_id": 1}, "/api/detail")[0] == 409  # already asked for
        assert post(op, {"image_id": 5}, "/api/detail")[0] == 404
        assert post(op, {"image_id": "1"}, "/api/detail")[0] == 400
        assert get_json(op, "/api/state")["pending"][0]["detail_asked"] is True
        core.step(2.0)
        [asked] = [m for m in published if isinstance(m, DetailRequest)]
        assert (asked.image_id, asked.layer, asked.max_bytes) == (1, 1, 800)

        layer = fit_refinement(rgb, [base.data], max_bytes=asked.max_bytes)
        core.handle_message(
            Refinement(
                mission_id=MISSION,
                image_id=1,
                layer=1,
                stamp_s=3.0,
                width_px=layer.width_px,
                height_px=layer.height_px,
                layer_data=layer.data,
            ),
            3.0,
        )
        [p] = get_json(op, "/api/state")["pending"]
        assert (p["bytes"], p["layers"], p["detail_asked"]) == (len(base.data) + len(layer.data), 1, False)
        assert p["image_url"] == "/images/1.jpg?v=1"
        status, ctype, body = get(op, p["image_url"])
        assert status == 200 and ctype == "image/png" and body[:4] == b"\x89PNG"  # the refined view
        core.close()
    with build_operator(config.operator_spec()) as op:  # a restart: the cost and the view are still there
        core = StationCore(config, Store(config.data_dir), op, published.append, now=10.0)
        [p] = get_json(op, "/api/state")["pending"]
        assert (p["bytes"], p["layers"]) == (len(base.data) + len(layer.data), 1)
        core.close()
