"""The modem transcript of a split link running over emulated modems on real ptys (sim/modems/water.py):
each side's ``tx`` bytes are exactly what the water read from that side's pty and its ``rx`` bytes what the
water wrote to it (the water's own byte counts are the independent oracle), and with ``record`` the side's
MCAP record carries the same records on /link-<side>/modem."""

from __future__ import annotations

import json
import time

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("serial")

from corobot.link.simulator import TOPSIDE, VEHICLE  # noqa: E402
from corobot.link.transcript import read_transcript  # noqa: E402
from corobot.shared import topics  # noqa: E402
from tests.integration.test_split_link import PRESET, M, _field, label, label_request  # noqa: E402


@pytest.fixture
def recorded_field(tmp_path):
    yield from _field(tmp_path, "transparent", PRESET, record=True)


def wait_until(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def test_every_modem_byte_each_way_is_in_the_transcript_and_the_record(recorded_field):
    field = recorded_field
    field["vehicle"].put(topics.vehicle_out(M, "label_request"), label_request(3))
    field["topside"].wait_for(lambda it: it[1] == topics.topside_in(M, "label_request"), 20.0)
    field["topside"].put(topics.topside_out(M, "label"), label(3))
    field["vehicle"].wait_for(lambda it: it[1] == topics.vehicle_in(M, "label"), 20.0)
    shell = field["water"].shell
    links = {link.config.side: link for link in field["links"]}

    def agree() -> bool:  # once the link acks have crossed too, nothing more moves
        return all(
            links[s].transcript.counters["tx_bytes"] == shell.bytes_in[s]
            and links[s].transcript.counters["rx_bytes"] == shell.bytes_out[s]
            for s in (VEHICLE, TOPSIDE)
        )

    def settled() -> bool:  # agreeing for 2 s on end: the link acks have crossed too, nothing more moves
        return wait_until(agree) and not wait_until(lambda: not agree(), 2.0)

    assert wait_until(settled, 30.0), ({s: links[s].transcript.counters for s in links}, shell.stats())
    field["stop"].set()
    for t in field["threads"]:
        t.join(10.0)
    assert field["results"] == {VEHICLE: 0, TOPSIDE: 0}
    counts = {s: dict(links[s].transcript.counters) for s in links}  # the file holds all, shutdown's included
    # a label request up is longer than a label down: the directions cannot agree by chance
    assert shell.bytes_in[VEHICLE] > shell.bytes_in[TOPSIDE] > 0
    for side in (VEHICLE, TOPSIDE):
        recs = list(read_transcript(field["tmp"] / side / "modem-transcript.jsonl"))
        assert {r["side"] for r in recs} == {side}
        for d in ("tx", "rx"):
            mine = [r for r in recs if r["dir"] == d]
            assert sum(len(r["data"]) for r in mine) == counts[side][f"{d}_bytes"]
            stamps = [r["t_s"] for r in mine]
            assert stamps == sorted(stamps) and all(r["utc"].endswith("Z") for r in mine)
        # the same records in the side's MCAP record, channel /link-<side>/modem
        from corobot.shared.record import read_record

        messages, truncated = read_record(field["tmp"] / side / "mission.mcap")
        assert not truncated
        in_record = [json.loads(m.data) for m in messages if m.topic == f"/link-{side}/modem"]
        assert [(r["dir"], r["hex"]) for r in in_record] == [(r["dir"], r["hex"]) for r in recs]
