"""Transparent modem driver and emulator: COBS against published vectors, framing on any chunking,
garbage and oversize as counted drops, pacing to the channel's timing."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link.modems import DRIVERS
from corobot.link.modems.transparent import (
    CobsError,
    CobsReader,
    TransparentDriver,
    cobs_decode,
    cobs_encode,
    encode_transmission,
)
from corobot.link.presets import preset
from corobot.sim.modems import EMULATORS
from corobot.sim.modems.transparent import TransparentEmulator

# Cheshire & Baker's encoding, as tabulated on Wikipedia's "Consistent Overhead Byte Stuffing" page.
WIKIPEDIA_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
    (bytes(range(0, 255)), b"\x01\xff" + bytes(range(1, 255)) + b"\x01"),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
]


@pytest.mark.parametrize("raw, encoded", WIKIPEDIA_VECTORS)
def test_cobs_matches_the_published_examples(raw, encoded):
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=700))
@settings(max_examples=300, deadline=None)
def test_cobs_round_trips_and_never_emits_a_zero(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254  # the fixed, small overhead is why COBS
    assert cobs_decode(enc) == data


@pytest.mark.parametrize("bad", [b"", b"\x05\x11", b"\x03\x11\x00", b"\x00"])
def test_cobs_decode_refuses_what_encode_cannot_produce(bad):
    with pytest.raises(CobsError):
        cobs_decode(bad)


def fsk0():
    up, down = preset("whoi-fsk0")
    return up, down


def test_registries_build_the_transparent_pair():
    up, down = fsk0()
    d = DRIVERS["transparent"](side="vehicle", tx=up, rx=down)
    e = EMULATORS["transparent"](side="vehicle", tx=up, rx=down)
    assert isinstance(d, TransparentDriver) and isinstance(e, TransparentEmulator)
    assert d.name == "transparent" and d.frame_bytes == 32 and d.frames_per_transmission == 1


def test_driver_paces_to_the_channel_half_duplex_fsk0():
    up, down = fsk0()
    d = TransparentDriver(tx=up, rx=down)
    assert not d.ready(0.0)  # not started
    d.start(0.0)
    assert d.ready(0.0)
    out = d.transmit([bytes(range(1, 31))], 10.0)
    assert out.to_port == cobs_encode(bytes(range(1, 31))) + b"\x00\x00"
    # hand-computed: 3 s overhead + 30 B * 8 / 80 bps = 6 s on the air, + 1000 m / 1500 m/s in the water
    left, free = 10.0 + 3.0 + 3.0, 10.0 + 6.0 + 1000 / 1500
    assert d.next_deadline() == pytest.approx(left)
    assert d.tick(left - 1e-6).transmitted == 0
    assert d.tick(left).transmitted == 1
    assert not d.ready(free - 1e-6) and d.ready(free)
    assert d.next_deadline() == pytest.approx(free)
    d.tick(free)
    assert d.next_deadline() is None  # nothing left to wake for: no busy loop
    with pytest.raises(ValueError):
        d.transmit([bytes(33)], free)  # above frame_bytes: a caller bug, said loudly


def test_driver_full_duplex_iridium_is_free_when_the_last_bit_left():
    up, down = preset("iridium-sbd")
    d = TransparentDriver(tx=up, rx=down)
    d.start(0.0)
    d.transmit([bytes(100)], 0.0)
    assert d.ready(8.0 + 100 * 8 / 2400) and not d.ready(8.0 + 100 * 8 / 2400 - 1e-6)


def test_driver_reads_frames_from_any_chunking():
    up, down = fsk0()
    d = TransparentDriver(tx=up, rx=down)
    frames = [b"\x41\x00\x02", bytes(range(1, 33)), b"\x00" * 5]
    stream = encode_transmission(frames[:2]) + encode_transmission(frames[2:])
    got = []
    for i in range(len(stream)):  # one byte at a time
        out = d.feed(stream[i : i + 1], 0.0)
        assert not out.errors
        got += out.frames
    assert got == frames


def test_garbage_and_oversize_are_counted_drops_and_the_stream_resynchronises():
    up, down = fsk0()
    d = TransparentDriver(tx=up, rx=down)
    good = bytes(range(1, 20))
    out = d.feed(
        b"\x09\x01\x02\x00" + cobs_encode(bytes(40)) + b"\x00" + b"\xff" * 200 + b"\x00" + cobs_encode(good) + b"\x00",
        0.0,
    )
    assert out.frames == [good]
    assert len(out.errors) == 3  # bad COBS, a 40 B frame on a 32 B link, 200 B with no delimiter
    assert all("\n" not in e for e in out.errors)


@given(st.binary(max_size=400))
@settings(max_examples=200, deadline=None)
def test_random_bytes_never_raise_and_yield_only_short_frames(junk):
    up, down = fsk0()
    d = TransparentDriver(tx=up, rx=down)
    out = d.feed(junk, 0.0)
    assert all(len(f) <= down.frame_bytes for f in out.frames)
    e = TransparentEmulator(tx=up, rx=down)
    eo = e.feed(junk, 0.0)
    assert all(len(f) <= up.frame_bytes for tx in eo.to_water for f in tx)


def test_reader_bounds_its_buffer():
    r = CobsReader(10)
    packets, errors = r.feed(b"\x05" * 11)
    assert packets == [] and len(errors) == 1
    packets, errors = r.feed(b"\x05\x00\x02\x07\x00")  # tail of the runaway packet skipped, then a good one
    assert packets == [b"\x07"] and not errors


def test_emulator_groups_frames_into_transmissions():
    up, down = preset("whoi-psk5")  # 8 frames per transmission
    e = TransparentEmulator(tx=up, rx=down)
    out = e.feed(encode_transmission([b"\x01", b"\x02\x03"]) + encode_transmission([b"\x04"]), 0.0)
    assert out.to_water == [[b"\x01", b"\x02\x03"], [b"\x04"]]
    nine = [bytes([i + 1]) for i in range(9)]
    out = e.feed(b"".join(cobs_encode(f) + b"\x00" for f in nine), 0.0)  # no end marker: a full packet goes
    assert out.to_water == [nine[:8]]
    assert e.feed(b"\x00", 0.0).to_water == [nine[8:]]
    assert e.from_water(b"\x00\x11", 1.0).to_port == b"\x01\x02\x11\x00"


def test_a_frame_heard_after_a_hand_over_moves_the_estimated_start_half_duplex_only():
    """Half duplex: the modem held our packet while the far side's was in the water."""
    up, down = preset("whoi-psk5")
    d = TransparentDriver(tx=up, rx=down)
    d.start(0.0)
    d.transmit([bytes(100)], 10.0)
    on_air = 3.0 + 100 * 8 / 5000
    assert d.next_deadline() == pytest.approx(10.0 + on_air)
    d.feed(encode_transmission([b"\x01\x02"]), 12.0)  # the far side's frame arrives: ours had not started
    assert d.next_deadline() == pytest.approx(12.0 + on_air)
    assert not d.ready(12.0 + on_air + 1000 / 1500 - 1e-6) and d.tick(12.0 + on_air).transmitted == 1
    assert d.ready(12.0 + on_air + 1000 / 1500)
    up, down = preset("iridium-sbd")
    d = TransparentDriver(tx=up, rx=down)
    d.start(0.0)
    d.transmit([bytes(100)], 10.0)
    d.feed(encode_transmission([b"\x01\x02"]), 12.0)  # full duplex: both directions at once, no deferral
    assert d.next_deadline() == pytest.approx(10.0 + 8.0 + 100 * 8 / 2400)
