"""More detail over the real relay and real Zenoh peers: a DetailRequest down, a Refinement up, both intact."""

from __future__ import annotations

import pytest

zenoh = pytest.importorskip("zenoh")

from test_relay_zenoh import M, world  # noqa: E402,F401 - the relay-in-a-thread fixture and its mission

from corobot.shared import codec, topics  # noqa: E402
from corobot.shared.messages import DetailRequest, Refinement  # noqa: E402
from corobot.vehicle.thumbnail import fit_best_thumbnail, fit_refinement  # noqa: E402


def test_detail_request_down_and_refinement_up_through_the_relay(world):  # noqa: F811
    import numpy as np

    vehicle, topside = world["vehicle"], world["topside"]
    ask = codec.encode(DetailRequest(mission_id=M, image_id=5, layer=1, max_bytes=600, stamp_s=1.0))
    topside.put(topics.topside_out(M, topics.DETAIL_REQUEST), ask)
    _, key, payload = vehicle.wait_for(lambda it: it[1] == topics.vehicle_in(M, topics.DETAIL_REQUEST), 20.0)
    assert payload == ask

    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    base = fit_best_thumbnail(img, max_bytes=300)
    layer = fit_refinement(img, [base.data], max_bytes=600)
    up = codec.encode(
        Refinement(
            mission_id=M,
            image_id=5,
            layer=1,
            stamp_s=2.0,
            width_px=layer.width_px,
            height_px=layer.height_px,
            layer_data=layer.data,
        )
    )
    vehicle.put(topics.vehicle_out(M, topics.REFINEMENT), up)
    _, key, payload = topside.wait_for(lambda it: it[1] == topics.topside_in(M, topics.REFINEMENT), 30.0)
    assert payload == up  # several frames at 640 bps, reassembled byte for byte
    stats = topside.stats(lambda s: s["directions"]["up"]["sent"]["acked_by_class"].get("refinement") == 1, 30.0)
    assert stats["directions"]["down"]["offered"]["by_class"]["detail_request"]["messages"] == 1
