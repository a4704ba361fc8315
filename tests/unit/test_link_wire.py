"""link.wire v2 (optional CRC, packed payloads, datagrams) and how endpoints of different formats refuse each other."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link import wire
from corobot.link.endpoint import Endpoint
from corobot.link.gateway import wire_options
from corobot.link.queues import QueueConfig
from corobot.shared import auth, codec
from corobot.shared.errors import ConfigError
from corobot.shared.messages import Ack, LabelRequest, ack_for

KEY = bytes(range(32))
PLAIN = QueueConfig(priority=1.0, max_len=8)
RELIABLE = QueueConfig(priority=5.0, ack_required=True, max_retries=2, retry_timeout_s=5.0, max_len=8)
V2 = {"wire_version": wire.VERSION_2, "frame_crc": False}


def endpoint(*, node_id=1, frame_bytes=32, queues=None, **kw) -> Endpoint:
    return Endpoint(
        queues or {"plain": PLAIN, "reliable": RELIABLE},
        frame_bytes=frame_bytes,
        frames_per_transmission=1,
        node_id=node_id,
        **kw,
    )


# -- hand-computed frames ---------------------------------------------------------------------------------


def test_v1_frames_are_unchanged_byte_for_byte():
    body = bytes([0x41, 0x10, 0x00, 0x07]) + b"x"  # v1 | node 1; data, to_end, class 0; id 7
    assert wire.encode_frame(1, [wire.DataRecord(0, 7, False, b"x")]) == body + bytes([wire.crc8(body)])
    assert wire.crc8(b"123456789") == 0xF4  # CRC-8/SMBUS check value


def test_v2_frames_by_hand():
    datagram = wire.DataRecord(2, 99, False, b"hi")  # a whole message, no ack: no id on the wire
    assert wire.encode_frame(1, [datagram], version=2, crc=False) == bytes([0x81, 0x12]) + b"hi"
    with_crc = bytes([0xA1, 0x12]) + b"hi"  # bit 5: a CRC follows
    assert wire.encode_frame(1, [datagram], version=2, crc=True) == with_crc + bytes([wire.crc8(with_crc)])
    reliable = wire.DataRecord(3, 0x0102, True, b"ok")  # ack_required | to_end | class 3, then the u16 id
    assert wire.encode_frame(5, [reliable], version=2, crc=False) == bytes([0x85, 0x33, 0x01, 0x02]) + b"ok"
    piece = wire.DataRecord(1, 0x0203, False, b"abc", offset=200, last=False)  # frag, offset 200 = c8 01
    assert wire.encode_frame(0, [piece], version=2, crc=False) == bytes([0x80, 0x51, 0x02, 0x03, 0xC8, 0x01]) + b"abc"
    assert wire.decode_frame(bytes([0x81, 0x12]) + b"hi") == (1, [wire.DataRecord(2, None, False, b"hi")])


def test_a_v1_receiver_can_never_take_a_v2_frame_for_one_of_its_own():
    """An old endpoint checks the CRC, then that the version bits say 1: a v2 header always says 2."""
    for crc in (False, True):
        for node in (0, 1, 31):
            frame = wire.encode_frame(node, [wire.DataRecord(0, 1, True, bytes(20))], version=2, crc=crc)
            assert frame[0] >> 6 == 2


def test_v2_node_ids_are_five_bits():
    with pytest.raises(ValueError, match="0..31"):
        wire.encode_frame(32, [], version=2)
    with pytest.raises(ValueError, match="CRC"):
        wire.encode_frame(1, [], version=1, crc=False)
    with pytest.raises(ConfigError, match="node_id"):
        endpoint(node_id=32, **V2)
    with pytest.raises(ConfigError, match="wire_version"):
        endpoint(frame_crc=False)
    with pytest.raises(ConfigError, match="wire_version"):
        endpoint(elide=b"\xa5dive7")


# -- round trips and the parser's invariant ---------------------------------------------------------------

records_v2 = st.lists(
    st.one_of(
        st.builds(
            lambda cls, wid, ack, data, off, last: wire.DataRecord(
                cls, None if off is None and not ack else wid, ack, data, off, last=True if off is None else last
            ),
            st.integers(0, 15),
            st.integers(0, 0xFFFF),
            st.booleans(),
            st.binary(max_size=40),
            st.one_of(st.none(), st.integers(0, 20000)),
            st.booleans(),
        ),
        st.builds(lambda ids: wire.AckRecord(tuple(ids)), st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=5)),
    ),
    max_size=4,
)


@settings(max_examples=300, deadline=None)
@given(records=records_v2, node=st.integers(0, 31), crc=st.booleans())
def test_v2_frames_decode_to_what_was_encoded(records, node, crc):
    records = [
        r
        for r in records
        if not (isinstance(r, wire.DataRecord) and r.offset is not None and not r.last and not r.data)
    ]  # an empty middle piece is refused by design
    frame = wire.encode_frame(node, records, version=2, crc=crc)
    assert wire.decode_frame(frame) == (node, records)


@settings(max_examples=500, deadline=None)
@given(frame=st.binary(max_size=64), header=st.sampled_from([0x80, 0x81, 0xA0, 0xA1, 0x9F, 0xBF]))
def test_decode_never_raises_anything_but_frame_error_on_v2_bytes(frame, header):
    try:
        wire.decode_frame(bytes([header]) + frame)
    except wire.FrameError:
        pass


def test_a_truncated_v2_frame_with_its_crc_is_refused():
    frame = wire.encode_frame(1, [wire.DataRecord(0, 4, True, bytes(range(20)))], version=2, crc=True)
    for n in range(len(frame)):
        with pytest.raises(wire.FrameError):
            wire.decode_frame(frame[:n])


# -- packed payloads ----------------------------------------------------------------------------------------


def sealed_ack(mission: str, image_id: int) -> bytes:
    request = LabelRequest(
        mission_id=mission,
        image_id=image_id,
        stamp_s=1.0,
        north_m=0.0,
        east_m=0.0,
        cell_ix=0,
        cell_iy=0,
        jpeg=b"\xff\xd8",
        selector="regret",
    )
    return auth.seal(KEY, int(auth.Sender.TOPSIDE), 12345, codec.encode(ack_for(request, stamp_s=1234.567)))


@pytest.mark.parametrize("mission", ["dive7", "m", "a-rather-long-mission-name-2026"])
def test_the_mission_id_is_left_out_of_a_sealed_message_and_put_back(mission):
    elide = msgpack.packb(mission)
    sealed = sealed_ack(mission, 300)
    packed = wire.pack_payload(sealed, elide)
    assert len(packed) == len(sealed) - len(elide) and packed[0] == 0x80 | int(auth.Sender.TOPSIDE)
    back = wire.unpack_payload(packed, elide)
    assert back == sealed
    assert isinstance(codec.decode(auth.open_(KEY, back).payload), Ack)  # the seal still verifies


def test_packing_leaves_what_it_cannot_shorten_and_escapes_what_would_look_packed():
    elide = msgpack.packb("dive7")
    other = sealed_ack("other", 3)
    assert wire.pack_payload(other, elide) == other  # another mission id at that place: unchanged
    plain = codec.encode(Ack(mission_id="dive7", acked_type="LabelRequest", acked_id=1, stamp_s=0.0))
    assert wire.pack_payload(plain, elide) == plain  # not sealed: unchanged
    for odd in (b"\x80", b"\x8f\x00\x01", b"\x85" + bytes(40)):
        assert wire.pack_payload(odd, elide) == b"\x80" + odd
        assert wire.unpack_payload(wire.pack_payload(odd, elide), elide) == odd
    with pytest.raises(wire.FrameError):
        wire.unpack_payload(b"\x80\x00", elide)  # an escape of something that needed none
    with pytest.raises(wire.FrameError):
        wire.unpack_payload(b"\x82" + bytes(5), elide)  # shorter than an envelope
    with pytest.raises(wire.FrameError):
        wire.unpack_payload(wire.pack_payload(sealed_ack("dive7", 1), elide), None)


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=60), elide=st.one_of(st.none(), st.binary(min_size=1, max_size=8)), data=st.data())
def test_pack_then_unpack_is_the_identity(payload, elide, data):
    if elide and data.draw(st.booleans()):  # often: a sealed-looking payload with the string at its place
        payload = bytes([0xE0 | data.draw(st.integers(1, 15))]) + bytes(15) + elide + payload
    assert wire.unpack_payload(wire.pack_payload(payload, elide), elide) == payload


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=60), elide=st.one_of(st.none(), st.binary(min_size=1, max_size=8)))
def test_unpack_never_raises_anything_but_frame_error(data, elide):
    try:
        wire.unpack_payload(data, elide)
    except wire.FrameError:
        pass


# -- endpoints --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "tx_options, rx_options",
    [
        ({}, V2),  # an old sender, a new receiver
        (V2, {}),  # a new sender, an old-format receiver
        (V2, {"wire_version": 2, "frame_crc": True}),  # no CRC where the receiver's modem needs one
    ],
)
def test_endpoints_of_different_formats_refuse_each_other_with_a_counted_reason(tx_options, rx_options):
    tx, rx = endpoint(**tx_options), endpoint(node_id=2, **rx_options)
    tx.push("reliable", b"label 17", 0.0)
    tx.push("plain", b"heartbeat", 0.0)
    frames = tx.next_transmission(0.0)
    assert [d for f in frames for d in rx.receive(f, 1.0)] == []
    assert rx.stats.wrong_version == len(frames) and rx.stats.malformed == 0 and rx.acks_owed() == 0


def test_a_receiver_without_need_of_a_crc_still_takes_a_frame_with_one():
    tx, rx = endpoint(wire_version=2, frame_crc=True), endpoint(node_id=2, **V2)
    tx.push("plain", b"hello", 0.0)
    assert [d.payload for f in tx.next_transmission(0.0) for d in rx.receive(f, 1.0)] == [b"hello"]


def test_a_whole_message_without_ack_is_a_datagram_and_a_reliable_one_keeps_its_id():
    tx, rx = endpoint(**V2), endpoint(node_id=2, **V2)
    tx.push("plain", bytes(29), 0.0)  # 32 B frame: header + type + 29 B, no id and no CRC
    [frame] = tx.next_transmission(0.0)
    assert len(frame) == 31 and tx.queued() == 0
    [d] = rx.receive(frame, 1.0)
    assert d.msg_id == -1 and d.payload == bytes(29)
    tx.push("reliable", bytes(20), 2.0)
    [frame] = tx.next_transmission(2.0)
    assert len(frame) == 1 + 1 + 2 + 20
    assert [d.payload for d in rx.receive(frame, 3.0)] == [bytes(20)] and rx.acks_owed() == 1
    assert rx.receive(frame, 4.0) == [] and rx.stats.duplicates == 1  # a reliable one is still de-duplicated


@pytest.mark.parametrize("image_id", [3, 300, 65535])
def test_the_topside_acknowledgement_of_a_request_fits_one_fsk0_frame(image_id):
    """At 80 bps the station's Ack of each label request took two packets (33-36 B sealed, 27 B of room); now
    29-30 B packed in 30 B of room, for every image id below 65536."""
    options = wire_options("dive7", frame_crc=False)  # as over a Micro-Modem
    tx, rx = endpoint(queues={"ack": PLAIN}, **options), endpoint(node_id=2, queues={"ack": PLAIN}, **options)
    sealed = sealed_ack("dive7", image_id)
    tx.push("ack", sealed, 0.0)
    frames = tx.next_transmission(0.0)
    assert len(frames) == 1 and tx.queued() == 0
    assert [d.payload for d in rx.receive(frames[0], 1.0)] == [sealed]


def test_a_paced_class_fills_room_only_with_what_it_can_finish_there():
    """After its heartbeat went, the topside put the first 15 bytes of the next one in the room an Ack left;
    its pace then held the rest for 11 minutes, past the receiver's reassembly timeout: wasted."""
    q = {"data": QueueConfig(priority=5.0), "hb": QueueConfig(priority=0.5, max_len=1, link_share=0.02)}
    tx = endpoint(queues=q, transmission_s=6.9, **V2)
    tx.push("hb", bytes(40), 0.0)  # two frames
    assert len(tx.next_transmission(0.0)) == 1 and len(tx.next_transmission(7.0)) == 1  # done: paced now
    tx.push("hb", bytes(40), 8.0)
    tx.push("data", bytes(10), 8.0)
    [frame] = tx.next_transmission(14.0)
    _, records = wire.decode_frame(frame)
    assert [r.class_index for r in records] == [0]  # the data alone, no first piece of the heartbeat
    assert tx.queued("hb") == 1


@pytest.mark.parametrize("driver, crc", [("micromodem", False), ("iridium", False), ("transparent", True)])
def test_a_split_link_half_drops_the_crc_only_over_a_modem_that_checks_its_frames(driver, crc):
    from corobot.link.modems import DRIVERS
    from corobot.link.presets import preset
    from corobot.link.split_core import SplitCore

    up, down = preset("iridium-sbd" if driver == "iridium" else "whoi-fsk0")
    core = SplitCore("vehicle", DRIVERS[driver](side="vehicle", tx=up, rx=down), up, down, mission_id="dive7")
    assert core.endpoint.wire_version == wire.VERSION_3 and core.endpoint.frame_crc is crc
    assert core.endpoint.elide == msgpack.packb("dive7")


def test_a_paced_class_waits_for_the_transmissions_its_message_took_not_an_estimate():
    """The 29-byte Ack crossed in one 32-byte frame, but the pace counted two (its length over a 3-byte
    record header's room): the station acknowledged a request every 137 s at 80 bps, fewer than it got."""
    q = {"ack": QueueConfig(priority=9.0, max_len=8, link_share=0.1)}
    tx = endpoint(queues=q, transmission_s=6.9, **V2)
    tx.push("ack", bytes(29), 0.0)
    tx.push("ack", bytes(29), 0.0)
    assert len(tx.next_transmission(0.0)) == 1
    nothing = tx.next_transmission(1.0)
    assert not nothing and nothing.until_s == pytest.approx(69.0)  # one transmission / 0.1
    big = endpoint(queues=q, transmission_s=6.9, **V2)
    big.push("ack", bytes(60), 0.0)  # three frames of 27 B (a piece's header is 4 bytes)
    assert [len(big.next_transmission(t)) for t in (0.0, 7.0, 14.0)] == [1, 1, 1]
    big.push("ack", bytes(29), 15.0)
    assert big.next_transmission(15.0).until_s == pytest.approx(14.0 + 3 * 69.0)


def test_the_stations_hello_goes_before_a_command_it_makes_verifiable():
    """At 80 bps the START published right after the station's hello answer took the next two packets; the
    vehicle, not knowing the run yet, refused it as another run's, and the START waited 227 s for its repeat."""
    from corobot.link.presets import DEFAULT_QUEUES

    tx = Endpoint(
        DEFAULT_QUEUES,
        frame_bytes=32,
        frames_per_transmission=1,
        node_id=0,
        transmission_s=6.9,
        default_retry_timeout_s=30.0,
        **V2,
    )
    classes = tx.classes
    tx.push("hello", bytes(38), 0.0)  # a station's hello: 17-byte envelope and a heartbeat
    tx.push("command", bytes(40), 4.0)
    frames = [f for t in (6.9, 13.8) for f in tx.next_transmission(t)]
    assert [classes[wire.decode_frame(f)[1][0].class_index] for f in frames] == ["hello", "hello"]


@settings(max_examples=200, deadline=None)
@given(size=st.integers(0, 500), frame_bytes=st.integers(8, 80), sealed=st.booleans(), data=st.data())
def test_v2_any_permutation_with_duplicates_delivers_a_reliable_message_exactly_once(size, frame_bytes, sealed, data):
    options = wire_options("dive7", frame_crc=data.draw(st.booleans()))
    tx, rx = endpoint(frame_bytes=frame_bytes, **options), endpoint(frame_bytes=frame_bytes, node_id=2, **options)
    payload = data.draw(st.binary(min_size=size, max_size=size))
    if sealed:  # a sealed message of this mission: its mission id is left out on the wire
        payload = bytes([0xE1]) + bytes(15) + msgpack.packb("dive7") + payload
    tx.push("reliable", payload, 0.0)
    frames = []
    while out := tx.next_transmission(0.0):
        frames += out
    extra = data.draw(st.lists(st.sampled_from(frames), max_size=len(frames)))
    order = data.draw(st.permutations(frames + extra))
    got = [d for f in order for d in rx.receive(f, 1.0)]
    assert [d.payload for d in got] == [payload]


@settings(max_examples=300, deadline=None)
@given(frame=st.binary(max_size=64), crc=st.booleans())
def test_random_bytes_into_a_v3_endpoint_never_raise(frame, crc):
    rx = endpoint(**wire_options("dive7", frame_crc=crc))
    rx.receive(frame, 0.0)
    rx.receive(bytes([0xC1]) + frame, 0.0)  # a v3 header without a CRC: the records are parsed
    assert rx.stats.frames_received == 2


def test_a_split_link_half_reports_frames_of_another_wire_format():
    from corobot.link.modems import DRIVERS
    from corobot.link.presets import preset
    from corobot.link.split_core import SplitCore

    up, down = preset("whoi-fsk0")
    core = SplitCore("topside", DRIVERS["micromodem"](side="topside", tx=down, rx=up), up, down, mission_id="dive7")
    old = wire.encode_frame(1, [wire.DataRecord(0, 7, False, b"x")])  # a v1 frame from the vehicle's node
    core.endpoint.receive(old, 1.0)
    assert core.stats()["directions"]["up"]["receiver"]["wrong_version_frames"] == 1
