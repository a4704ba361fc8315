"""link.wire v3: numbered pieces for messages that need no ack, and what they save at FSK rate 0."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link import wire
from corobot.link.endpoint import Endpoint
from corobot.link.queues import QueueConfig

PLAIN = QueueConfig(priority=1.0, max_len=8)
RELIABLE = QueueConfig(priority=5.0, ack_required=True, max_retries=2, retry_timeout_s=5.0, max_len=8)
V3 = {"wire_version": wire.VERSION_3, "frame_crc": False}


def endpoint(*, node_id=1, frame_bytes=32, **kw) -> Endpoint:
    return Endpoint(
        {"plain": PLAIN, "reliable": RELIABLE},
        frame_bytes=frame_bytes,
        frames_per_transmission=1,
        node_id=node_id,
        **kw,
    )


def frames_of(tx: Endpoint, now: float = 0.0) -> list[bytes]:
    out: list[bytes] = []
    while sent := tx.next_transmission(now):
        out += sent
    return out


# -- hand-computed frames ---------------------------------------------------------------------------------


def test_v3_pieces_by_hand():
    piece = wire.DataRecord(6, 2, False, b"abc", offset=5, last=False, indexed=True)  # seq 2, index 5
    frame = wire.encode_frame(1, [piece], version=3, crc=False)
    assert frame == bytes([0xC1, 0x56, 2 << 5 | 5]) + b"abc"  # v3 | node 1; frag, to_end, class 6; seq/index
    assert wire.decode_frame(frame) == (1, [piece])
    last = wire.DataRecord(6, 7, False, b"z", offset=30, last=True, indexed=True)  # seq 7, index 30: 0xFE
    assert wire.encode_frame(0, [last], version=3, crc=False) == bytes([0xC0, 0xD6, 0xFE]) + b"z"
    long = wire.DataRecord(6, 0x0203, False, b"abc", offset=200, last=False)  # the long form after 0xFF
    assert wire.encode_frame(0, [long], version=3, crc=False) == bytes([0xC0, 0x56, 0xFF, 2, 3, 0xC8, 1]) + b"abc"
    acked = wire.DataRecord(3, 0x0203, True, b"abc", offset=200, last=False)  # a reliable piece: as in v2
    assert wire.encode_frame(0, [acked], version=3, crc=False) == bytes([0xC0, 0x73, 2, 3, 0xC8, 1]) + b"abc"


def test_v3_refuses_what_a_piece_byte_cannot_say():
    with pytest.raises(wire.FrameError, match="piece index 31"):
        wire.decode_frame(bytes([0xC0, 0x56, 0x1F]) + b"abc")  # index 31 is only the escape's
    with pytest.raises(ValueError, match="numbered"):
        wire.encode_frame(0, [wire.DataRecord(0, 1, False, b"x", offset=0, last=False, indexed=True)], version=2)
    with pytest.raises(ValueError, match="seq 0..7"):
        wire.encode_frame(0, [wire.DataRecord(0, 8, False, b"x", offset=0, last=False, indexed=True)], version=3)
    assert wire.data_record_size(3, offset=5, to_end=True, piece="indexed") == 5


records_v3 = st.lists(
    st.one_of(
        st.builds(
            lambda cls, seq, index, data, last: wire.DataRecord(cls, seq, False, data, index, last, True),
            st.integers(0, 15),
            st.integers(0, 7),
            st.integers(0, wire.MAX_PIECES - 1),
            st.binary(min_size=1, max_size=40),
            st.booleans(),
        ),
        st.builds(
            lambda cls, wid, ack, data, off: wire.DataRecord(
                cls, wid if ack or off is not None else None, ack, data, off
            ),
            st.integers(0, 15),
            st.integers(0, 0xFFFF),
            st.booleans(),
            st.binary(min_size=1, max_size=40),
            st.one_of(st.none(), st.integers(0, 20000)),
        ),
        st.builds(lambda ids: wire.AckRecord(tuple(ids)), st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=5)),
    ),
    max_size=4,
)


@settings(max_examples=300, deadline=None)
@given(records=records_v3, node=st.integers(0, 31), crc=st.booleans())
def test_v3_frames_decode_to_what_was_encoded(records, node, crc):
    frame = wire.encode_frame(node, records, version=3, crc=crc)
    assert wire.decode_frame(frame) == (node, records)


@settings(max_examples=500, deadline=None)
@given(frame=st.binary(max_size=64), header=st.sampled_from([0xC0, 0xC1, 0xE0, 0xE1, 0xDF, 0xFF]))
def test_decode_never_raises_anything_but_frame_error_on_v3_bytes(frame, header):
    try:
        wire.decode_frame(bytes([header]) + frame)
    except wire.FrameError:
        pass


# -- endpoints --------------------------------------------------------------------------------------------


def test_a_label_request_goes_in_fewer_fsk0_frames_than_in_v2():
    """380 bytes in 32-byte frames: v2 pieces carry 27-28 bytes (type, u16 id, 1-2 byte offset), v3 ones 29
    (type, seq/index): ceil(380 / 29) = 14 frames against 15."""
    payload = bytes(random.Random(1).randbytes(380))
    counts = {}
    for version in (2, 3):
        tx = endpoint(wire_version=version, frame_crc=False)
        rx = endpoint(node_id=2, wire_version=version, frame_crc=False)
        tx.push("plain", payload, 0.0)
        frames = frames_of(tx)
        assert [d.payload for f in frames for d in rx.receive(f, 1.0)] == [payload]
        counts[version] = len(frames)
    assert counts == {2: 15, 3: 14}


def test_numbered_pieces_of_a_lost_message_give_way_to_the_next():
    tx, rx = endpoint(**V3), endpoint(node_id=2, **V3)
    first, second = bytes(range(100)), bytes(range(100, 200))
    tx.push("plain", first, 0.0)
    lost = frames_of(tx)
    tx.push("plain", second, 1.0)
    for frame in lost[:-1]:  # the first message's last piece is lost
        assert rx.receive(frame, 2.0) == []
    got = [d.payload for f in frames_of(tx, 1.0) for d in rx.receive(f, 3.0)]
    assert got == [second] and rx.stats.pieces_superseded == len(lost) - 1
    assert rx.next_deadline() is None  # nothing of the first is left waiting


def test_a_restarted_sender_reusing_a_sequence_number_is_not_merged_with_its_old_pieces():
    """Both start at seq 0: the new message's first piece holds other bytes at index 0, so the old ones go."""
    rx = endpoint(node_id=2, **V3)
    old, new = endpoint(**V3), endpoint(**V3)
    old.push("plain", bytes(100), 0.0)
    for frame in frames_of(old)[:2]:
        rx.receive(frame, 1.0)
    new.push("plain", bytes(range(100)), 5.0)
    assert [d.payload for f in frames_of(new, 5.0) for d in rx.receive(f, 6.0)] == [bytes(range(100))]


@settings(max_examples=150, deadline=None)
@given(sizes=st.lists(st.integers(0, 300), min_size=1, max_size=12), frame_bytes=st.integers(8, 64), data=st.data())
def test_v3_any_loss_delivers_only_whole_messages_that_were_sent(sizes, frame_bytes, data):
    """Numbered pieces over an in-order channel that loses frames: every delivery is one of the messages
    sent, whole, in order; every message whose frames all arrived is delivered (eight sequence numbers, so
    wrap-around is exercised)."""
    tx, rx = endpoint(frame_bytes=frame_bytes, **V3), endpoint(frame_bytes=frame_bytes, node_id=2, **V3)
    sent, expected, got = [], [], []
    for i, size in enumerate(sizes):
        payload = bytes([i]) * size
        tx.push("plain", payload, float(i))
        frames = frames_of(tx, float(i))
        keep = data.draw(st.lists(st.booleans(), min_size=len(frames), max_size=len(frames)))
        sent.append(payload)
        if all(keep):
            expected.append(payload)
        got += [d.payload for f, k in zip(frames, keep) if k for d in rx.receive(f, float(i))]
    assert all(g in sent for g in got)
    assert [g for g in got if g in expected] == expected


def test_a_message_too_long_for_31_pieces_goes_in_the_long_form():
    tx, rx = endpoint(**V3), endpoint(node_id=2, **V3)
    payload = bytes(random.Random(2).randbytes(29 * 31 + 1))
    tx.push("plain", payload, 0.0)
    frames = frames_of(tx)
    assert all(wire.decode_frame(f)[1][0].indexed is False for f in frames)
    assert [d.payload for f in frames for d in rx.receive(f, 1.0)] == [payload]


def test_v2_and_v3_endpoints_refuse_each_other():
    for tx_v, rx_v in ((2, 3), (3, 2)):
        tx = endpoint(wire_version=tx_v, frame_crc=False)
        rx = endpoint(node_id=2, wire_version=rx_v, frame_crc=False)
        tx.push("plain", bytes(100), 0.0)
        frames = frames_of(tx)
        assert [d for f in frames for d in rx.receive(f, 1.0)] == [] and rx.stats.wrong_version == len(frames)


def test_numbered_pieces_never_completed_are_dropped_after_the_reassembly_timeout():
    tx, rx = endpoint(**V3), endpoint(node_id=2, reassembly_timeout_s=60.0, **V3)
    tx.push("plain", bytes(100), 0.0)
    rx.receive(frames_of(tx)[0], 1.0)
    assert rx.next_deadline() == 61.0
    rx.poll(61.0)
    assert rx.stats.reassembly_timeouts == 1 and rx.next_deadline() is None


def test_a_piece_cut_short_by_an_ack_waits_when_it_would_leave_too_few_indices():
    """899 bytes need exactly 31 pieces of 29 (a 32-byte frame without CRC): a first piece cut to 26 bytes by
    an ack riding in front would leave 873 bytes for 30 indices, which is one piece too few. The piece waits
    for a fresh frame instead, so the ack goes alone and the message still goes whole."""
    tx, rx = endpoint(**V3), endpoint(node_id=2, **V3)
    rx.push("reliable", b"label", 0.0)
    tx.receive(frames_of(rx)[0], 0.5)  # tx now owes rx an ack
    payload = bytes(random.Random(3).randbytes(29 * 31))
    tx.push("plain", payload, 1.0)
    frames = frames_of(tx, 1.0)
    assert [type(r).__name__ for r in wire.decode_frame(frames[0])[1]] == ["AckRecord"]
    pieces = [r for f in frames[1:] for r in wire.decode_frame(f)[1]]
    assert [r.offset for r in pieces] == list(range(31)) and all(r.indexed for r in pieces)
    assert [d.payload for f in frames for d in rx.receive(f, 2.0)] == [payload]
