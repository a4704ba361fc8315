"""Channel timing, blackouts, half duplex and loss, with hand-computed numbers."""

from __future__ import annotations

import dataclasses

import pytest

from corobot.link.channel import Channel, ChannelConfig, DuplexMedium, Link
from corobot.shared.errors import ConfigError


def cfg(**kw) -> ChannelConfig:
    base = dict(
        bitrate_bps=80.0, frame_bytes=32, frames_per_transmission=2, overhead_s_per_transmission=2.0, latency_s=0.5
    )
    base.update(kw)
    return ChannelConfig(**base)


# -- exact timing --------------------------------------------------------------


def test_delivery_times_are_exact():
    ch = Channel(cfg())
    busy = ch.transmit([b"a" * 32, b"b" * 16], now=10.0)
    # last bit leaves at 10 + 2 + 48*8/80 = 16.8
    assert busy == pytest.approx(16.8)
    assert ch.poll(15.69) == []
    # frame 0: 10 + 2 + 32*8/80 + 0.5 = 15.7 ; frame 1: 10 + 2 + 48*8/80 + 0.5 = 17.3
    assert ch.poll(15.7 + 1e-9) == [(pytest.approx(15.7), b"a" * 32)]
    assert ch.next_deadline() == pytest.approx(16.8)  # transmitter frees before the next delivery
    assert not ch.can_transmit(16.79)
    assert ch.can_transmit(16.8)
    assert ch.next_deadline() == pytest.approx(17.3)
    assert ch.poll(100.0) == [(pytest.approx(17.3), b"b" * 16)]
    assert ch.next_deadline() is None
    assert ch.stats.frames_delivered == 2 and ch.stats.bytes_delivered == 48


def test_latency_from_range():
    config = ChannelConfig(bitrate_bps=1000.0, frame_bytes=100, range_m=3000.0)
    assert config.one_way_latency_s == pytest.approx(2.0)
    ch = Channel(config)
    ch.transmit([bytes(100)], now=0.0)
    [(t, _)] = ch.poll(10.0)
    assert t == pytest.approx(0.8 + 2.0)


def test_back_to_back_transmissions_keep_order():
    ch = Channel(cfg(frames_per_transmission=1, overhead_s_per_transmission=0.0, latency_s=1.0))
    t = 0.0
    for i in range(5):
        t = ch.transmit([bytes([i]) * 10], now=t)
    got = ch.poll(100.0)
    assert [f[0] for _, f in got] == [0, 1, 2, 3, 4]
    assert [d for d, _ in got] == pytest.approx([1 + 1.0 * k for k in range(1, 6)])


@pytest.mark.parametrize(
    "frames, message",
    [
        ([], "at least one"),
        ([b"x"] * 3, "frames_per_transmission"),
        ([b"x" * 33], "frame_bytes"),
    ],
)
def test_transmit_rejects_bad_transmissions(frames, message):
    with pytest.raises(ValueError, match=message):
        Channel(cfg()).transmit(frames, now=0.0)


def test_transmit_while_busy_is_refused():
    ch = Channel(cfg())
    ch.transmit([b"x"], now=0.0)
    with pytest.raises(ValueError, match="busy"):
        ch.transmit([b"y"], now=1.0)


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(bitrate_bps=0.0), "bitrate_bps"),
        (dict(frame_bytes=0), "frame_bytes"),
        (dict(range_m=100.0), "latency_s"),  # both latency_s and range_m
        (dict(latency_s=None), "latency_s"),  # neither
        (dict(loss_probability=1.5), "loss_probability"),
        (dict(frames_per_transmission=0), "frames_per_transmission"),
        (dict(overhead_s_per_transmission=-1.0), "overhead_s_per_transmission"),
        (dict(blackouts=((5.0, 4.0),)), "blackouts[0]"),
        (dict(seed=-1), "seed"),
    ],
)
def test_config_validation_names_the_field(change, field):
    with pytest.raises(ConfigError) as info:
        cfg(**change).validate()
    assert info.value.field == field


# -- blackouts -----------------------------------------------------------------


def test_blackout_refuses_transmission_and_says_until_when():
    ch = Channel(cfg(blackouts=((5.0, 9.0),)))
    assert not ch.can_transmit(5.0)
    assert ch.next_transmit_time(6.0) == 9.0
    assert ch.next_deadline() == 9.0
    with pytest.raises(ValueError, match="blackout"):
        ch.transmit([b"x"], now=6.0)
    assert ch.can_transmit(9.0)


def test_blackout_drops_frames_in_flight():
    ch = Channel(cfg(frames_per_transmission=2, blackouts=((5.0, 6.0),)))
    # starts at 0: frame 0 arrives 0 + 2 + 3.2 + 0.5 = 5.7 (crosses the blackout): lost
    ch.transmit([bytes(32), bytes(32)], now=0.0)
    assert ch.poll(100.0) == []
    assert ch.stats.frames_lost_blackout == 2
    # starts at 6 (blackout over): delivered
    ch2 = Channel(cfg(frames_per_transmission=1, blackouts=((5.0, 6.0),)))
    ch2.transmit([bytes(8)], now=0.0)  # arrives 0 + 2 + 0.8 + 0.5 = 3.3, before the blackout
    assert [d for d, _ in ch2.poll(4.0)] == [pytest.approx(3.3)]


def test_transmitter_freeing_into_a_blackout_waits_for_its_end():
    ch = Channel(cfg(blackouts=((3.0, 20.0),)))
    ch.transmit([b"x"], now=0.0)  # busy until 2.1
    assert ch.next_transmit_time(0.0) == pytest.approx(2.1)
    assert ch.next_transmit_time(2.5) == 2.5
    assert ch.next_transmit_time(3.0) == 20.0


# -- half duplex ---------------------------------------------------------------


def test_half_duplex_blocks_the_other_side_until_delivery():
    link = Link(cfg(half_duplex=True, frames_per_transmission=1), cfg(half_duplex=True, frames_per_transmission=1))
    busy = link.up.transmit([bytes(32)], now=0.0)
    assert busy == pytest.approx(2 + 3.2 + 0.5)  # medium occupied until the last bit arrives
    assert not link.down.can_transmit(1.0)
    assert not link.down.can_transmit(5.6)
    assert not link.up.can_transmit(5.6)
    assert link.down.next_transmit_time(1.0) == pytest.approx(5.7)
    assert link.down.can_transmit(5.7) and link.up.can_transmit(5.7)
    with pytest.raises(ValueError):
        link.down.transmit([b"x"], now=3.0)


def test_full_duplex_directions_are_independent():
    link = Link(cfg(), cfg())
    link.up.transmit([bytes(32)], now=0.0)
    assert link.down.can_transmit(0.0)
    link.down.transmit([bytes(32)], now=0.0)
    assert len(link.up.poll(10.0)) == 1 and len(link.down.poll(10.0)) == 1


def test_link_directions_must_agree_on_duplex():
    with pytest.raises(ConfigError) as info:
        Link(cfg(half_duplex=True), cfg(half_duplex=False))
    assert info.value.field == "half_duplex"


def test_medium_ignores_own_occupancy():
    medium = DuplexMedium()
    a = Channel(cfg(half_duplex=True), medium=medium)
    b = Channel(cfg(half_duplex=True), medium=medium)
    a.transmit([b"x"], now=0.0)
    assert medium.free_at(a) == float("-inf")
    assert medium.free_at(b) == pytest.approx(2.0 + 0.1 + 0.5)


# -- loss ----------------------------------------------------------------------


def _loss_pattern(seed: int, p: float, n: int = 4000) -> list[bool]:
    ch = Channel(ChannelConfig(bitrate_bps=1e9, frame_bytes=8, latency_s=0.0, loss_probability=p, seed=seed))
    t = 0.0
    pattern = []
    for i in range(n):
        t = ch.transmit([i.to_bytes(4, "big")], now=t)
        pattern.append(bool(ch.poll(t + 1e-3)))
    return pattern


def test_loss_rate_matches_probability_and_is_seeded():
    pattern = _loss_pattern(seed=3, p=0.3)
    lost = pattern.count(False) / len(pattern)
    assert 0.27 < lost < 0.33  # ~4.6 sigma band for n=4000
    assert _loss_pattern(seed=3, p=0.3) == pattern
    assert _loss_pattern(seed=4, p=0.3) != pattern


def test_no_loss_and_total_loss_extremes():
    assert all(_loss_pattern(seed=0, p=0.0, n=200))
    assert not any(_loss_pattern(seed=0, p=1.0, n=200))


def test_config_is_frozen_and_slotted():
    c = cfg()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.bitrate_bps = 1.0  # type: ignore[misc]
    assert not hasattr(c, "__dict__")
