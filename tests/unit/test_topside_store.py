"""Topside store: round trip of every record kind, torn last lines, bad middle lines, image files."""

import json

from corobot.shared.messages import Ack, Label, LabelRequest, Telemetry
from corobot.topside.store import Store, message_record, request_from_record

JPEG = b"\xff\xd8\xff\xe0" + bytes(range(200)) + b"\xff\xd9"


def request(image_id, **kw):
    fields = dict(
        mission_id="m",
        image_id=image_id,
        stamp_s=12.5,
        north_m=1.25,
        east_m=-3.5,
        cell_ix=2,
        cell_iy=3,
        jpeg=JPEG,
        topics=(0.25, 0.75),
        selector="regret",
        utility=0.5,
        rank_of=9,
    )
    fields.update(kw)
    return LabelRequest(**fields)


def test_round_trip(tmp_path):
    store = Store(tmp_path)
    assert store.open().requests == {}
    rec = store.save_request(request(7), received_s=3.0)
    store.save_request(request(8, topics=None, utility=None, rank_of=None), received_s=4.0)
    store.save_label(
        message_record(Label(mission_id="m", image_id=7, interesting=True, operator="oracle", stamp_s=5.0))
    )
    store.save_ack(message_record(Ack(mission_id="m", acked_type="Label", acked_id=7, stamp_s=6.0)))
    store.save_telemetry(
        message_record(
            Telemetry(
                mission_id="m",
                stamp_s=1.0,
                north_m=0,
                east_m=0,
                depth_m=5,
                heading_rad=0,
                mission_step=1,
                reward_collected=0,
                reward_estimated=0.0,
                labels_known=0,
                queries_pending=1,
                queue_depth=0,
                state="running",
                autopilot_ok=True,
            )
        )
    )
    store.close()

    assert (tmp_path / "images" / "7.jpg").read_bytes() == JPEG
    assert rec["jpeg_path"] == "images/7.jpg" and rec["jpeg_bytes"] == len(JPEG) and "jpeg" not in rec
    line = json.loads((tmp_path / "telemetry.jsonl").read_text())
    assert line["type"] == "Telemetry" and line["state"] == "running"

    store2 = Store(tmp_path)
    loaded = store2.open()
    assert set(loaded.requests) == {7, 8}
    assert request_from_record(loaded.requests[7], store2.read_image(7)) == request(7)
    assert request_from_record(loaded.requests[8], JPEG) == request(8, topics=None, utility=None, rank_of=None)
    assert loaded.labels[7]["interesting"] is True and loaded.labels[7]["operator"] == "oracle"
    assert loaded.acked_labels == {7}
    assert loaded.bad_lines == loaded.torn_lines == 0
    store2.close()


def test_torn_last_line_is_cut_and_the_next_append_starts_clean(tmp_path):
    store = Store(tmp_path)
    store.open()
    for i in range(3):
        store.save_label(
            message_record(
                Label(mission_id="m", image_id=i, interesting=bool(i % 2), operator="oracle", stamp_s=float(i))
            )
        )
    store.close()
    path = tmp_path / "labels.jsonl"
    whole = path.read_bytes()
    path.write_bytes(whole[:-15])  # crash mid-write of the third line

    store = Store(tmp_path)
    loaded = store.open()
    assert sorted(loaded.labels) == [0, 1]
    assert loaded.torn_lines == 1
    store.save_label(
        message_record(Label(mission_id="m", image_id=9, interesting=True, operator="oracle", stamp_s=9.0))
    )
    store.close()
    lines = path.read_text().splitlines()
    assert [json.loads(line)["image_id"] for line in lines] == [0, 1, 9]


def test_complete_last_line_without_newline_is_kept(tmp_path):
    path = tmp_path / "acks.jsonl"
    path.write_text('{"type":"Ack","acked_type":"Label","acked_id":4}')  # no final newline
    store = Store(tmp_path)
    loaded = store.open()
    assert loaded.acked_labels == {4} and loaded.torn_lines == 0
    store.save_ack({"type": "Ack", "acked_type": "Label", "acked_id": 5})
    store.close()
    assert Store(tmp_path).load().acked_labels == {4, 5}


def test_bad_middle_line_is_skipped(tmp_path):
    (tmp_path / "labels.jsonl").write_text(
        '{"type":"Label","image_id":1,"interesting":true}\n'
        "\x00\x00garbage\n"
        "[1,2]\n"
        '{"type":"Label","image_id":2,"interesting":false}\n'
    )
    loaded = Store(tmp_path).load()
    assert sorted(loaded.labels) == [1, 2] and loaded.bad_lines == 2


def test_first_label_record_wins(tmp_path):
    (tmp_path / "labels.jsonl").write_text('{"image_id":1,"interesting":true}\n{"image_id":1,"interesting":false}\n')
    assert Store(tmp_path).load().labels[1]["interesting"] is True


def test_no_tmp_files_left_behind(tmp_path):
    store = Store(tmp_path)
    store.open()
    store.save_request(request(1), 0.0)
    store.close()
    assert sorted(p.name for p in (tmp_path / "images").iterdir()) == ["1.jpg"]
