"""SplitCore (one side of the split link, sans-IO) with the transparent driver, alone and joined to its twin
through the emulated water, in simulated time. The oracle for timing and counts is the relay (RelayCore, whose
own tests check it against closed forms) and hand-computed cases."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link.modems import DRIVERS
from corobot.link.modems.base import DriverOutput, ModemDriver
from corobot.link.presets import preset
from corobot.link.relay_core import Delivery, RelayCore
from corobot.link.split_core import ModemError, PortWrite, SplitCore
from corobot.shared import auth, codec, topics
from corobot.shared.errors import ConfigError
from corobot.shared.messages import Label, LabelRequest
from corobot.sim.modems.water import SimulatedSplitLink

M = "m1"
KEY = bytes(range(32))
V, T = "vehicle", "topside"


def label_request(image_id: int = 3, jpeg_bytes: int = 250) -> bytes:
    return codec.encode(
        LabelRequest(
            mission_id=M,
            image_id=image_id,
            stamp_s=1.0,
            north_m=1.0,
            east_m=2.0,
            cell_ix=1,
            cell_iy=2,
            jpeg=b"\xff\xd8" + bytes(jpeg_bytes),
            selector="regret",
        )
    )


def label(image_id: int = 3) -> bytes:
    return codec.encode(
        Label(mission_id=M, image_id=image_id, interesting=image_id % 2 == 0, operator="alice", stamp_s=2.0)
    )


def core(side: str = V, name: str = "whoi-fsk0", **kw) -> SplitCore:
    up, down = preset(name)
    tx, rx = (up, down) if side == V else (down, up)
    return SplitCore(
        side, DRIVERS["transparent"](side=side, tx=tx, rx=rx), up, down, mission_id=M, stats_period_s=None, **kw
    )


def writes(outputs) -> bytes:
    return b"".join(o.data for o in outputs if isinstance(o, PortWrite))


def labeller(t, d):
    """Topside answers every label request with its label, at once (the same script for relay and split)."""
    if d.kind == "label_request":
        image_id = codec.decode(auth.peel(d.payload) if auth.is_sealed(d.payload) else d.payload).image_id
        return [(T, topics.topside_out(M, "label"), label(image_id))]
    return []


def relay_run(
    name: str, requests: list[tuple[float, bytes]], until: float, seed: int, frame_crc: bool = True, **overrides
):
    """The same traffic through the relay: what it delivers, when (by default its frames with a CRC, as the
    transparent driver's in split_run; a Micro-Modem's or Iridium's frames carry none)."""
    up, down = preset(name, **overrides)
    core = RelayCore(up, down, mission_id=M, seed=seed, stats_period_s=None, frame_crc=frame_crc)
    pending = sorted(requests)
    got = []
    while True:
        t = core.next_deadline()
        t_offer = pending[0][0] if pending else math.inf
        t = min(t if t is not None else math.inf, t_offer)
        if t > until:
            break
        if pending and t_offer <= t:
            core.offer(V, topics.vehicle_out(M, "label_request"), pending.pop(0)[1], t_offer)
        for o in core.advance(t):
            if isinstance(o, Delivery):
                got.append((o.delivered_at_s, o.kind, o.payload))
                for side, key, payload in labeller(t, o):
                    core.offer(side, key, payload, t)
    return got, core


def split_run(name: str, requests: list[tuple[float, bytes]], until: float, seed: int, **overrides):
    up, down = preset(name, **overrides)
    link = SimulatedSplitLink("transparent", up, down, mission_id=M, seed=seed, on_delivery=labeller)
    for t, payload in sorted(requests):
        link.run_until(t)
        link.offer(V, topics.vehicle_out(M, "label_request"), payload, t)
    link.run_until(until)
    return [(t, d.kind, d.payload) for t, d in link.delivered], link


# -- against the relay -------------------------------------------------------------


@pytest.mark.parametrize("name", ["whoi-fsk0", "whoi-psk5", "iridium-sbd"])
def test_one_request_and_its_label_cross_exactly_as_through_the_relay(name):
    requests = [(0.0, label_request())]
    relay, _ = relay_run(name, requests, 3000.0, seed=3)
    split, _ = split_run(name, requests, 3000.0, seed=3)
    assert [k for _, k, _ in relay] == ["label_request", "label"]
    assert [(k, p) for _, k, p in split] == [(k, p) for _, k, p in relay]
    for (t_split, _, _), (t_relay, _, _) in zip(split, relay):
        assert t_split == pytest.approx(t_relay, abs=1e-9)


@pytest.mark.parametrize("name, loss", [("whoi-fsk0", 0.05), ("iridium-sbd", 0.2)])
def test_lossy_traffic_delivers_what_the_relay_delivers(name, loss):
    """Ten requests 300 s apart, lossy frames: labels are reliable, thumbnails are not; same seed."""
    requests = [(300.0 * i, label_request(image_id=i, jpeg_bytes=120)) for i in range(10)]
    relay, rcore = relay_run(name, requests, 4000.0, seed=11, loss_probability=loss)
    split, link = split_run(name, requests, 4000.0, seed=11, loss_probability=loss)
    count = lambda got, kind: sum(k == kind for _, k, _ in got)  # noqa: E731
    assert 3 <= count(relay, "label_request") < 10  # some thumbnails lost, some not
    assert count(relay, "label") == count(relay, "label_request")
    assert count(split, "label_request") == count(relay, "label_request")
    assert count(split, "label") == count(relay, "label")
    labels = [codec.decode(p).image_id for _, k, p in split if k == "label"]
    assert len(labels) == len(set(labels))  # delivered once each despite retransmissions
    stats = link.cores[T].stats()
    assert stats["directions"]["down"]["retransmissions"] >= 0
    assert stats["directions"]["up"]["delivered"]["messages"] == count(split, "label_request")


def test_sealed_envelopes_cross_unchanged():
    sealed = auth.Sealer(KEY, auth.Sender.VEHICLE).seal(label_request(jpeg_bytes=40))
    split, _ = split_run("whoi-psk5", [(1.0, sealed)], 100.0, seed=1)
    [(_, kind, payload)] = [x for x in split if x[1] == "label_request"]
    assert payload == sealed
    assert auth.open_(KEY, payload).payload == label_request(jpeg_bytes=40)  # the tag still verifies


# -- one side on its own ---------------------------------------------------------


def test_a_single_frame_label_goes_out_at_once_and_paces_the_next():
    c = core(T)
    assert writes(c.start(0.0)) == b""
    accepted = c.offer(topics.topside_out(M, "label"), label(), 5.0)
    assert accepted and accepted.kind == "label"
    out = c.advance(5.0)
    data = writes(out)
    assert data.endswith(b"\x00\x00") and data.count(b"\x00") == 2  # one COBS frame + end of transmission
    frame_len = len(data) - 3  # COBS adds one code byte for a frame under 254 B, plus two delimiters
    # hand-computed: 3 s overhead + frame_len * 8 / 80 bps + 1000 m / 1500 m/s before the driver is free again
    assert c.next_deadline() == pytest.approx(5.0 + 3.0 + frame_len * 0.1)
    c.offer(topics.topside_out(M, "label"), label(4), 6.0)
    assert writes(c.advance(6.0)) == b""  # the modem is still busy: the choice waits with the endpoint
    free = 5.0 + 3.0 + frame_len * 0.1 + 1000 / 1500
    c.advance(5.0 + 3.0 + frame_len * 0.1)
    assert writes(c.advance(free)) != b""


def test_wrong_payloads_are_rejected_before_the_queue():
    c = core(V)
    c.start(0.0)
    assert not c.offer(topics.topside_out(M, "label"), label(), 1.0)  # topside's key on the vehicle
    assert not c.offer(topics.vehicle_out("other", "label_request"), label_request(), 1.0)
    assert not c.offer(topics.vehicle_out(M, "label_request"), b"\x93junk", 1.0)
    assert not c.offer(topics.vehicle_out(M, "telemetry"), label_request(), 1.0)  # wrong kind for the key
    assert writes(c.advance(1.0)) == b""
    s = c.stats()
    assert s["malformed_received"] == 4
    assert s["rejected"][V]["by_reason"] == {"wrong_mission": 1, "wrong_side": 1, "undecodable": 1, "wrong_kind": 1}
    assert s["directions"]["up"]["queued"] == 0


@given(st.lists(st.binary(max_size=80), max_size=20))
@settings(max_examples=100, deadline=None)
def test_bytes_from_the_port_never_raise(chunks):
    c = core(T)
    c.start(0.0)
    for i, chunk in enumerate(chunks):
        for o in c.feed(chunk, float(i)):
            assert isinstance(o, (ModemError, Delivery, PortWrite))
        c.advance(float(i))
    s = c.stats()
    assert s["directions"]["up"]["delivered"]["messages"] <= len(chunks)


def test_own_echo_and_other_nodes_are_dropped_and_counted():
    v, t = core(V, "whoi-psk5"), core(T, "whoi-psk5")  # one frame carries the whole request
    v.start(0.0)
    t.start(0.0)
    v.offer(topics.vehicle_out(M, "label_request"), label_request(jpeg_bytes=5), 0.0)
    sent = writes(v.advance(0.0))
    assert not [o for o in v.feed(sent, 1.0) if isinstance(o, Delivery)]  # the modem echoed our own frame
    assert v.stats()["modem"]["foreign_frames"] == 1
    got = [o for o in t.feed(sent, 1.0) if isinstance(o, Delivery)]
    assert [d.key for d in got] == [topics.topside_in(M, "label_request")]


def test_a_restarted_sender_keeps_its_wire_ids_so_the_far_side_does_not_drop_new_messages():
    v = core(V)
    v.start(0.0)

    def send(t: SplitCore, payload: bytes, now: float) -> list[Delivery]:
        t.offer(topics.topside_out(M, "label"), payload, now)
        return [o for o in v.feed(writes(t.advance(now)), now + 10) if isinstance(o, Delivery)]

    first = core(T)
    first.start(0.0)
    # labels are reliable, so each carries a wire id the receiver remembers to drop repeats
    assert len(send(first, label(1), 0.0)) == 1
    saved = first.stats()
    resumed = core(T, first_wire_id=saved["next_wire_id"], base_stats=saved, mission_start_s=0.0, start_s=100.0)
    resumed.start(100.0)
    assert len(send(resumed, label(2), 100.0)) == 1
    assert resumed.stats()["restarts"] == 1
    assert resumed.stats()["directions"]["down"]["offered"]["messages"] == 2  # counts add up across the restart
    amnesiac = core(T, start_s=200.0)  # without the saved id it reuses wire id 0: a "duplicate"
    amnesiac.start(200.0)
    assert send(amnesiac, label(3), 200.0) == []
    assert v.stats()["directions"]["down"]["receiver"]["duplicates"] == 1


def test_a_restarted_sender_of_numbered_pieces_needs_no_saved_id():
    """A label request needs no ack, so it goes in numbered pieces (link.wire v3) with no wire id at all: a
    sender restarted without its saved ids is not mistaken for a repeat (over v2 both pieces were dropped)."""
    t = core(T, "whoi-psk5")
    t.start(0.0)

    def send(v: SplitCore, payload: bytes, now: float) -> list[Delivery]:
        v.offer(topics.vehicle_out(M, "label_request"), payload, now)
        return [o for o in t.feed(writes(v.advance(now)), now + 10) if isinstance(o, Delivery)]

    first, amnesiac = core(V, "whoi-psk5"), core(V, "whoi-psk5", start_s=100.0)
    first.start(0.0)
    amnesiac.start(100.0)
    assert len(send(first, label_request(1, 300), 0.0)) == 1  # 300 B: two frames, so two numbered pieces
    assert len(send(amnesiac, label_request(2, 300), 100.0)) == 1
    assert t.stats()["directions"]["up"]["receiver"]["duplicates"] == 0


class _Scripted(ModemDriver):
    """A driver that is busy until told otherwise and reports one error: the core's side of the contract."""

    name = "scripted"
    frame_bytes = 32
    frames_per_transmission = 1

    def __init__(self):
        self.is_ready = False
        self.sent: list[list[bytes]] = []

    def start(self, now):
        return DriverOutput(to_port=b"CONFIGURE\r\n")

    def ready(self, now):
        return self.is_ready

    def transmit(self, frames, now):
        assert self.is_ready, "transmit while not ready"
        self.sent.append(frames)
        self.is_ready = False
        return DriverOutput(to_port=b"TX\r\n")

    def feed(self, data, now):
        return DriverOutput(errors=["modem said: ERROR 7"])

    def tick(self, now):
        return DriverOutput()

    def next_deadline(self):
        return None


def test_the_core_transmits_only_when_the_driver_is_ready_and_passes_errors_up():
    up, down = preset("whoi-fsk0")
    d = _Scripted()
    c = SplitCore(V, d, up, down, mission_id=M, stats_period_s=None)
    assert writes(c.start(0.0)) == b"CONFIGURE\r\n"
    c.offer(topics.vehicle_out(M, "label_request"), label_request(jpeg_bytes=5), 1.0)
    assert writes(c.advance(1.0)) == b"" and d.sent == []
    d.is_ready = True
    assert writes(c.advance(2.0)) == b"TX\r\n" and len(d.sent) == 1
    [err] = [o for o in c.feed(b"whatever", 3.0) if isinstance(o, ModemError)]
    assert err.text == "modem said: ERROR 7" and c.stats()["modem"]["errors"] == 1


def test_stats_reports_follow_the_period_and_the_vehicle_reads_its_queue_depth():
    up, down = preset("whoi-fsk0")
    c = SplitCore(V, DRIVERS["transparent"](side=V, tx=up, rx=down), up, down, mission_id=M, stats_period_s=10.0)
    c.start(0.0)
    first = [o for o in c.advance(0.0) if hasattr(o, "stats")]
    assert len(first) == 1 and c.next_deadline() == 10.0
    c.offer(topics.vehicle_out(M, "label_request"), label_request(), 1.0)
    c.offer(topics.vehicle_out(M, "label_request"), label_request(4), 1.0)
    reports = [o for o in c.advance(25.0) if hasattr(o, "stats")]
    [r] = reports  # one report for the missed periods, on the grid
    assert r.key == topics.link_stats(M) and c.next_deadline() <= 30.0
    assert r.stats["directions"]["up"]["queued"] == 2  # what vehicle/zenoh_io.py reads


def test_bad_config_is_one_line():
    up, down = preset("whoi-fsk0")
    with pytest.raises(ConfigError, match="side"):
        SplitCore("middle", _Scripted(), up, down)
    with pytest.raises(ConfigError, match="mission_id"):
        SplitCore(V, _Scripted(), up, down, mission_id="a/b")
