"""vehicle/store.py: what the vehicle must not lose survives a torn write; the next append is not glued onto it."""

from __future__ import annotations

import numpy as np

from corobot.vehicle.store import VehicleStore


def test_round_trip(tmp_path):
    store = VehicleStore(tmp_path)
    store.setup()
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[1, 2] = (255, 10, 0)
    store.save_observation({"image_id": 1, "stamp_s": 1.0, "cell": [2, 3]}, rgb)
    store.save_request({"image_id": 1, "stamp_s": 2.0})
    store.save_label({"image_id": 1, "interesting": True, "stamp_s": 3.0})
    store.save_command({"command_id": 5, "command": "pause", "applied_s": 4.0})
    store.close()
    loaded = VehicleStore(tmp_path).load()
    assert loaded.observations == [{"image_id": 1, "stamp_s": 1.0, "cell": [2, 3]}]
    assert loaded.requests == [{"image_id": 1, "stamp_s": 2.0}]
    assert loaded.labels == [{"image_id": 1, "interesting": True, "stamp_s": 3.0}]
    assert loaded.commands == [{"command_id": 5, "command": "pause", "applied_s": 4.0}]
    assert np.array_equal(VehicleStore(tmp_path).load_image(1), rgb)
    assert not list((tmp_path / "images").glob(".*tmp"))


def test_a_torn_last_line_is_cut_before_the_next_append(tmp_path):
    """The bug: the torn line was skipped on reading but left, so the record after a restart was glued onto it."""
    store = VehicleStore(tmp_path)
    store.setup()
    for i in range(3):
        store.save_observation({"image_id": i, "stamp_s": float(i)}, None)
        store.save_label({"image_id": i, "interesting": i % 2 == 1})
    store.close()
    for name in ("observations.jsonl", "labels.jsonl"):
        path = tmp_path / name
        path.write_bytes(path.read_bytes()[:-9])  # the process died in the middle of the third record
    restarted = VehicleStore(tmp_path)  # the restarted process
    restarted.setup()
    loaded = restarted.load()
    assert [r["image_id"] for r in loaded.observations] == [0, 1]
    assert [r["image_id"] for r in loaded.labels] == [0, 1]
    restarted.save_observation({"image_id": 2, "stamp_s": 2.5}, None)
    restarted.save_label({"image_id": 2, "interesting": True})
    restarted.save_observation({"image_id": 3, "stamp_s": 3.0}, None)
    again = VehicleStore(tmp_path).load()
    assert [(r["image_id"], r["stamp_s"]) for r in again.observations] == [(0, 0.0), (1, 1.0), (2, 2.5), (3, 3.0)]
    assert [(r["image_id"], r["interesting"]) for r in again.labels] == [(0, False), (1, True), (2, True)]
    restarted.close()
