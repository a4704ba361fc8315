"""Endpoint protocol: queues, priority growth, TTL, fragments, acks/retries, dedup, malformed input."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link import wire
from corobot.link.channel import ChannelConfig
from corobot.link.endpoint import Acked, Delivered, Endpoint, Expired, NothingToSend, Reason
from corobot.link.queues import QueueConfig
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared.errors import ConfigError

RELIABLE = QueueConfig(priority=5.0, ack_required=True, max_retries=2, retry_timeout_s=5.0, max_len=8)
PLAIN = QueueConfig(priority=1.0, max_len=8)


def endpoint(queues=None, *, frame_bytes=32, frames=1, node_id=1, **kw) -> Endpoint:
    return Endpoint(
        queues or {"plain": PLAIN, "reliable": RELIABLE},
        frame_bytes=frame_bytes,
        frames_per_transmission=frames,
        node_id=node_id,
        **kw,
    )


def drain(ep: Endpoint, now: float, limit: int = 1000) -> list[bytes]:
    """All frames the endpoint wants to send at ``now``, transmission after transmission."""
    frames: list[bytes] = []
    for _ in range(limit):
        out = ep.next_transmission(now)
        if not out:
            return frames
        frames += out
    raise AssertionError("endpoint never ran dry")


def with_crc(body: bytes) -> bytes:
    return body + bytes([wire.crc8(body)])


def deliver(rx: Endpoint, frames: list[bytes], now: float) -> list[Delivered]:
    return [d for f in frames for d in rx.receive(f, now)]


# -- push, config --------------------------------------------------------------


def test_push_rejects_unknown_class_and_oversize_payload():
    ep = endpoint(max_payload_bytes=100)
    with pytest.raises(ValueError, match="unknown message class 'nope'.*plain"):
        ep.push("nope", b"x", 0.0)
    with pytest.raises(ValueError, match="max_payload_bytes"):
        ep.push("plain", bytes(101), 0.0)
    with pytest.raises(ValueError, match="bytes"):
        ep.push("plain", "text", 0.0)  # type: ignore[arg-type]


def test_ids_are_unique_and_increasing():
    ep = endpoint()
    ids = [ep.push("plain", b"x", 0.0) for _ in range(5)]
    assert ids == sorted(set(ids))


@pytest.mark.parametrize(
    "queues, kwargs, field",
    [
        ({}, {}, "queues"),
        ({"r": QueueConfig(ack_required=True)}, {}, "queues.r.retry_timeout_s"),
        ({"q": QueueConfig(max_len=0)}, {}, "queues.q.max_len"),
        ({"q": QueueConfig(order="lifo")}, {}, "queues.q.order"),  # type: ignore[arg-type]
        ({"q": PLAIN}, {"frame_bytes": 4}, "frame_bytes"),
        ({"q": PLAIN}, {"node_id": 64}, "node_id"),
        ({f"c{i}": PLAIN for i in range(17)}, {}, "queues"),
    ],
)
def test_bad_config_names_the_field(queues, kwargs, field):
    args = dict(frame_bytes=32, frames_per_transmission=1, node_id=1)
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        Endpoint(queues, **args)
    assert info.value.field == field


# -- nothing to send -----------------------------------------------------------


def test_nothing_to_send_reasons():
    ep = endpoint()
    empty = ep.next_transmission(0.0)
    assert isinstance(empty, NothingToSend) and empty.reason is Reason.EMPTY and not empty
    ep.push("reliable", b"hello", 0.0)
    assert ep.next_transmission(0.0)
    waiting = ep.next_transmission(1.0)
    assert waiting.reason is Reason.ALL_AWAITING_ACK and waiting.until_s == 5.0
    assert ep.next_deadline() == 5.0
    assert ep.next_transmission(5.0)  # retry due


# -- wire size -----------------------------------------------------------------


def test_small_message_costs_four_bytes_of_header():
    ep = endpoint()
    ep.push("plain", bytes(10), 0.0)
    [frame] = ep.next_transmission(0.0)
    assert len(frame) == 10 + 5  # frame header, record type, 16-bit id, CRC; no length on the last record


def test_fragments_fill_frames_exactly():
    ep = endpoint(frame_bytes=32)
    ep.push("plain", bytes(300), 0.0)
    frames = drain(ep, 0.0)
    assert all(len(f) <= 32 for f in frames)
    assert all(len(f) == 32 for f in frames[:-1])
    # 32 - header - CRC - type - id - offset: 26 data bytes while offset < 128, then 25
    assert len(frames) == 12
    assert sum(len(f) for f in frames) == 300 + 12 * 6 + 7  # offsets >= 128 take 2 bytes


# -- order and priority --------------------------------------------------------


def _first_classes(ep: Endpoint, now: float) -> list[str]:
    """Classes in the order the endpoint sends them (any receiver works: classes go by index)."""
    rx = Endpoint(
        {name: PLAIN for name in ep.classes}, frame_bytes=ep.frame_bytes, frames_per_transmission=1, node_id=2
    )
    return [d.msg_class for d in deliver(rx, drain(ep, now), now)]


def test_higher_priority_goes_first():
    q = {"low": QueueConfig(priority=1.0), "high": QueueConfig(priority=2.0)}
    ep = endpoint(q, frame_bytes=26)  # one 20-byte message per frame
    ep.push("low", bytes(20), 0.0)
    ep.push("high", bytes(20), 0.0)
    assert _first_classes(ep, 0.0) == ["high", "low"]


def test_priority_growing_with_waiting_time_changes_order():
    q = {"low": QueueConfig(priority=1.0, priority_growth_per_s=1.0), "high": QueueConfig(priority=2.0)}
    ep = endpoint(q, frame_bytes=26)
    ep.push("low", bytes(20), 0.0)
    ep.push("high", bytes(20), 5.0)
    # at t=5 "low" has waited 5 s: 1 + 5 * 1.0 = 6 > 2
    assert _first_classes(ep, 5.0) == ["low", "high"]
    # without growth the base priority decides
    q0 = {"low": QueueConfig(priority=1.0), "high": QueueConfig(priority=2.0)}
    ep0 = endpoint(q0, frame_bytes=26)
    ep0.push("low", bytes(20), 0.0)
    ep0.push("high", bytes(20), 5.0)
    assert _first_classes(ep0, 5.0) == ["high", "low"]


def test_sending_resets_a_class_to_base_priority():
    q = {"a": QueueConfig(priority=1.0, priority_growth_per_s=1.0), "b": QueueConfig(priority=3.0)}
    ep = endpoint(q, frame_bytes=26)
    for _ in range(3):
        ep.push("a", bytes(20), 0.0)
    ep.push("b", bytes(20), 10.0)
    # a: 1 + 10 = 11 beats b (3); once a has sent, it is back to 1 < 3
    assert _first_classes(ep, 10.0) == ["a", "b", "a", "a"]


@pytest.mark.parametrize("order, expected", [("fifo", [b"0", b"1", b"2"]), ("newest_first", [b"2", b"1", b"0"])])
def test_fifo_and_newest_first(order, expected):
    q = {"m": QueueConfig(order=order)}
    ep = endpoint(q, frame_bytes=8)  # one 1-byte message per frame... and no more
    for i in range(3):
        ep.push("m", str(i).encode(), float(i))
    rx = endpoint(q, frame_bytes=8, node_id=2)
    sent = []
    for frames in iter(lambda: ep.next_transmission(3.0), None):
        if not frames:
            break
        sent += [d.payload for d in deliver(rx, frames, 3.0)]
    assert sent == expected


def test_bounded_length_drops_oldest_and_reports_it():
    q = {"m": QueueConfig(order="newest_first", max_len=2)}
    ep = endpoint(q)
    first = ep.push("m", b"a", 0.0)
    ep.push("m", b"b", 1.0)
    ep.push("m", b"c", 2.0)
    assert ep.queued("m") == 2
    assert ep.stats.overflow_drops == 1
    assert ep.poll(2.0) == [Expired(first, "m", "overflow", 2.0)]


def test_ttl_expiry_is_reported_with_its_time():
    q = {"m": QueueConfig(ttl_s=10.0)}
    ep = endpoint(q)
    mid = ep.push("m", b"x", 1.0)
    assert ep.next_deadline() == 11.0
    assert ep.poll(10.9) == []
    assert ep.poll(30.0) == [Expired(mid, "m", "ttl", 11.0)]
    assert ep.next_transmission(30.0).reason is Reason.EMPTY
    assert ep.stats.expired_ttl == 1


# -- reassembly ----------------------------------------------------------------


def test_fragments_reassemble_out_of_order():
    tx, rx = endpoint(), endpoint(node_id=2)
    payload = bytes(random.Random(1).randrange(256) for _ in range(300))
    tx.push("plain", payload, 0.0)
    frames = drain(tx, 0.0)
    random.Random(2).shuffle(frames)
    got = deliver(rx, frames, 1.0)
    assert got == [Delivered("plain", payload, 0, 1, 1.0)]


@settings(max_examples=150, deadline=None, derandomize=True)
@given(size=st.integers(0, 700), frame_bytes=st.integers(8, 80), data=st.data())
def test_any_permutation_with_duplicates_delivers_exactly_once(size, frame_bytes, data):
    tx, rx = endpoint(frame_bytes=frame_bytes), endpoint(frame_bytes=frame_bytes, node_id=2)
    payload = data.draw(st.binary(min_size=size, max_size=size))
    tx.push("plain", payload, 0.0)
    frames = drain(tx, 0.0)
    extra = data.draw(st.lists(st.sampled_from(frames), max_size=len(frames)))
    order = data.draw(st.permutations(frames + extra))
    got = deliver(rx, list(order), 1.0)
    assert [d.payload for d in got] == [payload]


def test_lost_fragment_means_no_delivery_and_a_timeout():
    tx, rx = endpoint(), endpoint(node_id=2, reassembly_timeout_s=60.0)
    tx.push("plain", bytes(100), 0.0)
    frames = drain(tx, 0.0)
    assert deliver(rx, frames[:1] + frames[2:], 1.0) == []
    assert rx.next_deadline() == 61.0
    rx.poll(61.0)
    assert rx.stats.reassembly_timeouts == 1 and rx.next_deadline() is None


def test_retransmission_fills_holes_left_by_lost_fragments():
    tx, rx = endpoint(), endpoint(node_id=2)
    payload = bytes(range(200))
    tx.push("reliable", payload, 0.0)
    first = drain(tx, 0.0)
    assert deliver(rx, first[::2], 1.0) == []  # odd fragments lost
    second = drain(tx, 5.0)  # retry
    assert [d.payload for d in deliver(rx, second[1::2], 6.0)] == [payload]  # even ones lost this time
    assert tx.stats.retransmissions == 1


# -- acks and retries ----------------------------------------------------------


def test_retry_until_acked():
    tx, rx = endpoint(), endpoint(node_id=2)
    mid = tx.push("reliable", b"label", 0.0)
    drain(tx, 0.0)  # lost
    assert tx.next_transmission(4.9).reason is Reason.ALL_AWAITING_ACK
    retry = drain(tx, 5.0)
    assert [d.payload for d in deliver(rx, retry, 6.0)] == [b"label"]
    ack_frames = drain(rx, 6.0)
    assert len(ack_frames) == 1 and len(ack_frames[0]) == 5  # header + ack type + 16-bit id + CRC
    deliver(tx, ack_frames, 7.0)
    assert tx.poll(7.0) == [Acked(mid, "reliable", 7.0)]
    assert tx.queued() == 0 and tx.next_deadline() is None
    assert tx.stats.retransmissions == 1 and tx.stats.acks_received == 1


def test_retries_exhausted_expires():
    tx = endpoint()  # max_retries=2, retry_timeout_s=5
    mid = tx.push("reliable", b"label", 0.0)
    sends = []
    for t in (0.0, 5.0, 10.0, 15.0, 20.0):
        if tx.next_transmission(t):
            sends.append(t)
    assert sends == [0.0, 5.0, 10.0]
    assert tx.poll(20.0) == [Expired(mid, "reliable", "retries", 15.0)]
    assert tx.stats.expired_retries == 1 and tx.stats.retransmissions == 2


def test_duplicates_are_suppressed_and_re_acked():
    tx, rx = endpoint(), endpoint(node_id=2)
    tx.push("reliable", b"label", 0.0)
    frames = drain(tx, 0.0)
    assert len(deliver(rx, frames, 1.0)) == 1
    drain(rx, 1.0)  # the ack goes out... and is lost
    assert deliver(rx, frames, 6.0) == []  # retransmission
    assert rx.stats.duplicates == 1
    assert rx.acks_owed() == 1


def test_acks_piggyback_on_data():
    a, b = endpoint(), endpoint(node_id=2)
    a.push("reliable", b"req", 0.0)
    deliver(b, drain(a, 0.0), 1.0)
    b.push("plain", b"data", 1.0)
    [frame] = b.next_transmission(1.0)
    _, records = wire.decode_frame(frame)
    assert [type(r).__name__ for r in records] == ["AckRecord", "DataRecord"]
    got = deliver(a, [frame], 2.0)
    assert [d.payload for d in got] == [b"data"]
    assert [type(e).__name__ for e in a.poll(2.0)] == ["Acked"]


def test_unmatched_ack_is_counted_not_fatal():
    ep = endpoint()
    ep.receive(wire.encode_frame(2, [wire.AckRecord((77,))]), 0.0)
    assert ep.stats.acks_unmatched == 1


def test_wire_ids_wrap_around():
    ep = endpoint(first_wire_id=0xFFFF)
    rx = endpoint(node_id=2)
    ep.push("plain", b"a", 0.0)
    ep.push("plain", b"b", 0.0)
    assert sorted(d.msg_id for d in deliver(rx, drain(ep, 0.0), 0.0)) == [0, 0xFFFF]


# -- malformed input -----------------------------------------------------------


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=64))
def test_random_bytes_never_raise(frame):
    ep = endpoint()
    ep.receive(frame, 0.0)
    assert ep.stats.frames_received == 1


def test_truncated_and_bad_frames_are_counted():
    tx, rx = endpoint(), endpoint(node_id=2)
    tx.push("plain", b"hello world, this is long", 0.0)
    tx.push("reliable", b"x", 0.0)
    [frame] = tx.next_transmission(0.0)
    bad = [b"", frame[:1], frame[:-1], frame[:4], bytes([frame[0] ^ 0x01]) + frame[1:]]
    # well-formed CRC around a header of the wrong version, and a record whose length runs past the end
    bad.append(with_crc(bytes([0x01]) + frame[1:-1]))
    bad.append(with_crc(bytes([0x41, 0x00, 0x00, 0x01, 40]) + b"short"))
    for f in bad:
        assert rx.receive(f, 0.0) == []
    assert rx.stats.malformed == len(bad)


def test_contradictory_fragments_are_malformed():
    rx = endpoint(node_id=2)
    f1 = wire.encode_frame(1, [wire.DataRecord(0, 9, False, b"abcd", 0, last=False)])
    f2 = wire.encode_frame(1, [wire.DataRecord(1, 9, False, b"efgh", 4, last=True)])  # other class
    assert rx.receive(f1, 0.0) == [] and rx.receive(f2, 0.0) == []
    assert rx.stats.malformed == 1


def test_non_bytes_input_is_malformed():
    rx = endpoint()
    assert rx.receive(None, 0.0) == []  # type: ignore[arg-type]
    assert rx.stats.malformed == 1


# -- simulator -----------------------------------------------------------------


def simple(**kw) -> ChannelConfig:
    base = dict(bitrate_bps=80.0, frame_bytes=32, overhead_s_per_transmission=1.0, latency_s=0.5)
    base.update(kw)
    return ChannelConfig(**base)


SIM_QUEUES = {
    "req": QueueConfig(priority=1.0, order="newest_first", max_len=2),
    "lbl": QueueConfig(priority=5.0, ack_required=True, retry_timeout_s=20.0, max_retries=3),
}


def test_simulator_round_trip_exact_times():
    sim = LinkSimulator(simple(), simple(), SIM_QUEUES, seed=0)
    sim.push(VEHICLE, "req", bytes(10), now=0.0)
    # 15-byte frame: 0 + 1 + 15*8/80 + 0.5 = 3.0
    [(t1, side, msg)] = sim.run_until(3.0)
    assert (t1, side, msg.msg_class) == (pytest.approx(3.0), TOPSIDE, "req")
    sim.push(TOPSIDE, "lbl", bytes(5), now=3.0)
    # 10-byte frame: 3 + 1 + 1.0 + 0.5 = 5.5, then a 5-byte ack frame: 5.5 + 1 + 0.5 + 0.5 = 7.5
    [(t2, side, msg)] = sim.run_until(10.0)
    assert (t2, side, msg.msg_class) == (pytest.approx(5.5), VEHICLE, "lbl")
    [(t3, side, ev)] = sim.events()
    assert side == TOPSIDE and isinstance(ev, Acked) and t3 == pytest.approx(7.5)


def test_simulator_next_deadline_walks_events():
    sim = LinkSimulator(simple(), simple(), SIM_QUEUES, seed=0)
    sim.push(VEHICLE, "req", bytes(10), now=0.0)
    assert sim.next_deadline() == pytest.approx(2.5)  # transmitter frees
    sim.run_until(sim.next_deadline())
    assert sim.next_deadline() == pytest.approx(3.0)  # delivery
    assert len(sim.run_until(sim.next_deadline())) == 1
    assert sim.next_deadline() is None


def test_simulator_refuses_time_travel_and_unknown_side():
    sim = LinkSimulator(simple(), simple(), SIM_QUEUES)
    sim.run_until(5.0)
    with pytest.raises(ValueError, match="back in time"):
        sim.push(VEHICLE, "req", b"x", now=4.0)
    with pytest.raises(ValueError, match="unknown side"):
        sim.push("moon", "req", b"x", now=6.0)


def _lossy_run(seed: int):
    up = simple(loss_probability=0.3)
    sim = LinkSimulator(up, up, SIM_QUEUES, seed=seed)
    log = []
    for k in range(10):
        sim.push(VEHICLE, "req", bytes(60), now=30.0 * k)
        for t, side, msg in sim.run_until(30.0 * k + 29.0):
            log.append((round(t, 9), side, msg.payload))
    return log, sim.stats()


def test_simulator_is_deterministic_by_seed():
    assert _lossy_run(5) == _lossy_run(5)
    assert _lossy_run(5) != _lossy_run(6)


@pytest.mark.parametrize("seed", range(5))
def test_simulator_reliable_label_survives_loss(seed):
    lossy = simple(loss_probability=0.5)
    queues = {"lbl": QueueConfig(ack_required=True, retry_timeout_s=10.0, max_retries=40)}
    sim = LinkSimulator(lossy, lossy, queues, seed=seed)
    mid = sim.push(TOPSIDE, "lbl", b"\x01", now=0.0)
    got = sim.run_until(1000.0)
    assert [(s, m.payload) for _, s, m in got] == [(VEHICLE, b"\x01")]  # exactly once
    [(_, side, event)] = sim.events()
    assert side == TOPSIDE and isinstance(event, Acked) and event.msg_id == mid
    stats = sim.stats()
    # retry timeout (10 s) > round trip (~6 s): every retransmission answers exactly one lost frame
    # (the label or its ack), and every lost ack shows up as a duplicate at the vehicle
    lost = stats["up"]["frames_lost_random"] + stats["down"]["frames_lost_random"]
    assert stats[TOPSIDE]["retransmissions"] == lost
    assert stats[VEHICLE]["duplicates"] == stats["up"]["frames_lost_random"]


def test_half_duplex_sides_take_turns():
    hd = simple(half_duplex=True)
    sim = LinkSimulator(hd, hd, {"m": QueueConfig(max_len=50)}, seed=0)
    for _ in range(4):
        sim.push(VEHICLE, "m", bytes(20), now=0.0)
        sim.push(TOPSIDE, "m", bytes(20), now=0.0)
    got = sim.run_until(1000.0)
    sides = [s for _, s, _ in got]
    # vehicle went first (tie at t=0), then turns alternate: neither side starves
    assert sides == [TOPSIDE, VEHICLE] * 4
    times = [t for t, _, _ in got]
    slot = 1.0 + 25 * 8 / 80 + 0.5  # 4.0 s per turn: overhead + airtime + propagation
    assert times == pytest.approx([slot * (k + 1) for k in range(8)])


def test_replaced_newest_first_message_keeps_its_class_waiting_time():
    """Telemetry that is replaced every second still climbs in priority and gets through."""
    q = {
        "tele": QueueConfig(priority=0.0, priority_growth_per_s=1.0, order="newest_first", max_len=1),
        "bulk": QueueConfig(priority=2.5, max_len=100),
    }
    ep = endpoint(q, frame_bytes=26)  # one 20-byte message per frame
    rx = endpoint(q, frame_bytes=26, node_id=2)
    for _ in range(50):
        ep.push("bulk", bytes(20), 0.0)
    sent = []
    for t in range(8):
        ep.push("tele", t.to_bytes(20, "big"), float(t))
        sent += [(t, d.msg_class) for d in deliver(rx, ep.next_transmission(float(t)), float(t))]
    # tele waits from t=0 (replacements keep the clock): 0 + 1.0 * 3 > 2.5 at t=3; its queue
    # is then empty until the push at t=4, so it waits from 4 and wins again at 7
    assert [t for t, c in sent if c == "tele"] == [3, 7]
    assert ep.stats.overflow_drops == 6


def test_simulator_waits_out_a_blackout():
    up = simple(blackouts=((0.0, 10.0),))
    sim = LinkSimulator(up, simple(), SIM_QUEUES, seed=0)
    sim.push(VEHICLE, "req", bytes(10), now=1.0)
    assert sim.next_deadline() == 10.0
    [(t, side, _)] = sim.run_until(100.0)
    assert side == TOPSIDE and t == pytest.approx(10.0 + 1.0 + 1.5 + 0.5)


def test_simulator_loses_frames_caught_by_a_blackout_and_retries():
    up = simple(blackouts=((2.0, 3.0),))
    queues = {"lbl": QueueConfig(ack_required=True, retry_timeout_s=10.0, max_retries=3)}
    sim = LinkSimulator(up, simple(), queues, seed=0)
    sim.push(VEHICLE, "lbl", bytes(10), now=0.0)  # would arrive at 3.0: lost in the blackout
    [(t, _, _)] = sim.run_until(100.0)
    assert t == pytest.approx(10.0 + 3.0)  # retried at 10
    assert sim.stats()["up"]["frames_lost_blackout"] == 1


# -- link_share: background classes paced to the link ------------------------------------------------


def test_a_paced_class_waits_its_share_of_the_transmitters_time():
    """Hand-computed: 32 B frames, 1 per transmission of 10 s; a 20 B heartbeat (one transmission) with
    link_share 0.1 may go again 1 x 10 / 0.1 = 100 s after it went; a 60 B one (three transmissions at
    32 - 2 - 3 = 27 B a frame) 300 s after its last piece went. Other classes are not held back meanwhile."""
    paced = QueueConfig(priority=0.5, order="newest_first", max_len=1, link_share=0.1)
    ep = endpoint({"heartbeat": paced, "plain": PLAIN}, transmission_s=10.0)
    ep.push("heartbeat", b"h" * 20, 0.0)
    assert ep.next_transmission(0.0)
    ep.push("heartbeat", b"h" * 20, 5.0)
    nothing = ep.next_transmission(5.0)
    assert nothing == NothingToSend(Reason.PACED, 100.0) and ep.next_deadline() == 100.0
    ep.push("plain", b"p" * 10, 6.0)
    assert ep.next_transmission(6.0)  # the unpaced class goes at once
    assert not ep.next_transmission(99.9)
    assert ep.next_transmission(100.0)
    ep.push("heartbeat", b"H" * 60, 100.0)
    assert not ep.next_transmission(150.0)  # paced from the 20 B one
    assert len(drain(ep, 200.0)) == 3  # the 60 B message whole: pacing never cuts a message
    ep.push("heartbeat", b"h", 201.0)
    assert not ep.next_transmission(499.9) and ep.next_transmission(500.0)


def test_without_a_transmission_time_nothing_is_paced():
    ep = endpoint({"heartbeat": QueueConfig(link_share=0.01, max_len=4)})
    for i in range(3):
        ep.push("heartbeat", b"h%d" % i, 0.0)
    drain(ep, 0.0)
    assert ep.queued() == 0  # all three went at once, unpaced


def test_bad_link_share_names_the_field():
    with pytest.raises(ConfigError, match="queues.heartbeat.link_share"):
        endpoint({"heartbeat": QueueConfig(link_share=1.5)})


def test_background_traffic_costs_a_thumbnail_little_at_80_bps():
    """The processes' own traffic (vehicle telemetry every 10 s and heartbeat every 5 s, topside heartbeat
    every 1 s, the acks) beside a 300 B thumbnail request and its label at whoi-fsk0: paced, the round trip
    is within 30 % of the idle link's; unpaced it was 2.2 times it (246 s against 111 s)."""
    import numpy as np

    from corobot.sim.study.link_channel import BackgroundTraffic, LinkChannel
    from corobot.sim.world.camera import Camera
    from corobot.sim.world.maps import TopicMap
    from corobot.vehicle.executive import QueryRequest

    z = np.random.default_rng(0).dirichlet(np.ones(4), size=(8, 8))

    def round_trips(background):
        ch = LinkChannel(
            "whoi-fsk0", interest=np.zeros((8, 8), bool), camera=Camera(TopicMap(z)), step_s=1.0, background=background
        )
        out, t = [], 0
        for k in range(4):
            ch.send(
                QueryRequest(
                    image_id=k, stamp_s=t, cell=(k, 2), z=z[k, 2], selector="uniform", utility=0.0, n_candidates=1
                ),
                t,
            )
            t0 = t
            while not ch.poll(t := t + 1)[0]:
                assert t - t0 < 2000
            out.append(t - t0)
        return sum(out[1:]) / 3

    idle = round_trips(
        BackgroundTraffic(vehicle_telemetry_s=None, vehicle_heartbeat_s=None, topside_heartbeat_s=None, acks=True)
    )
    busy = round_trips(BackgroundTraffic())
    assert busy <= 1.3 * idle, (busy, idle)


def test_a_message_partly_sent_is_finished_before_a_newer_one_replaces_it():
    """Newest-first, one slot, at 32 B frames: a 40 B heartbeat takes two transmissions. A newer one pushed
    between them must not waste the first half (it used to: at 80 bps the topside's 1 s heartbeats sent first
    halves for ever and none arrived); the first is finished, then the newer goes."""
    hb = QueueConfig(priority=1.0, order="newest_first", max_len=1)
    tx, rx = endpoint({"heartbeat": hb}), endpoint({"heartbeat": hb}, node_id=2)
    got = []
    tx.push("heartbeat", b"A" * 40, 0.0)
    for frame in tx.next_transmission(0.0):
        got += rx.receive(frame, 0.0)
    tx.push("heartbeat", b"B" * 40, 1.0)
    for t in (2.0, 3.0, 4.0):
        out = tx.next_transmission(t)
        for frame in out or []:
            got += rx.receive(frame, t)
    assert [d.payload for d in got] == [b"A" * 40, b"B" * 40]


def test_a_paced_class_rides_in_room_left_by_a_frame_that_goes_anyway():
    paced = QueueConfig(priority=9.0, max_len=8, link_share=0.1)
    ep = endpoint({"ack": paced, "plain": PLAIN}, transmission_s=10.0)
    rx = endpoint({"ack": paced, "plain": PLAIN}, node_id=2)
    ep.push("ack", b"a1", 0.0)
    assert ep.next_transmission(0.0)
    ep.push("ack", b"a2", 1.0)
    assert ep.next_transmission(1.0) == NothingToSend(Reason.PACED, 100.0)  # alone it waits...
    ep.push("plain", b"p" * 10, 2.0)
    got = [d.payload for f in ep.next_transmission(2.0) for d in rx.receive(f, 2.0)]
    assert sorted(got) == [b"a2", b"p" * 10]  # ...but fills the room beside data going anyway


def test_a_message_partly_handed_out_outlives_its_ttl_until_finished():
    """Telemetry at 80 bps: its first piece goes in a gap, a label request takes the next frames for longer
    than the telemetry's TTL. The pieces already in the water are not thrown away: the rest goes when the
    class gets its turn again, and the receiver has the whole message."""
    q = {"bg": QueueConfig(priority=1.0, ttl_s=30.0), "fg": QueueConfig(priority=5.0, max_len=8)}
    tx, rx = endpoint(q), endpoint(q, node_id=2)
    tx.push("bg", bytes(range(60)), 0.0)  # three 32-byte frames
    first = tx.next_transmission(0.0)
    tx.push("fg", bytes(1500), 1.0)  # about 55 frames
    busy = [f for t in range(1, 40) for f in (tx.next_transmission(float(t)) or [])]
    assert not deliver(rx, first + busy, 40.0) and tx.poll(40.0) == []  # the foreground message goes on
    got = deliver(rx, drain(tx, 45.0), 45.0)
    assert sorted(d.msg_class for d in got) == ["bg", "fg"]
    assert [d.payload for d in got if d.msg_class == "bg"] == [bytes(range(60))]
    assert tx.stats.expired_ttl == 0


def test_a_message_partly_handed_out_expires_once_the_receiver_gave_its_pieces_up():
    q = {"bg": QueueConfig(priority=1.0, ttl_s=30.0), "fg": QueueConfig(priority=5.0, max_len=64)}
    tx = endpoint(q, reassembly_timeout_s=100.0)
    tx.push("bg", bytes(60), 0.0)
    tx.next_transmission(0.0)
    for i in range(64):
        tx.push("fg", bytes(200), 1.0 + i)
    assert tx.poll(99.0) == []
    expired = [e for e in tx.poll(101.0) if isinstance(e, Expired)]
    assert [(e.msg_class, e.reason, e.at_s) for e in expired] == [("bg", "ttl", 100.0)]
