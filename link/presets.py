"""Channel presets from real devices, and corobot's default message classes.

One table, :data:`PRESETS`: per device, an ``up`` (vehicle -> topside) and a
``down`` (topside -> vehicle) :class:`~link.channel.ChannelConfig`. Where the
numbers come from:

``whoi-fsk0``
    WHOI Micro-Modem, rate 0 (FSK, frequency-hopping): 80 bps, one 32-byte
    frame per packet (Freitag et al., "The WHOI Micro-Modem: an acoustic
    communications and navigation system for multiple platforms", OCEANS 2005;
    the Micro-Modem-2 User's Guide rate table; Goby-Acomms MMDriver docs).
    Each packet is preceded by a cycle-init mini-packet and the modem's
    acquisition and turnaround, a few seconds in practice: 3 s here. Latency is
    range / 1500 m/s, default range 1000 m (0.67 s). Half duplex.
``whoi-psk5``
    Micro-Modem rate 5 (PSK): about 5000 bps burst, eight 256-byte frames per
    packet (same sources). Same 3 s per-packet overhead (mini-packet + PSK
    probe), range 1000 m, half duplex.
``nanomodem``
    Newcastle University Nanomodem v3 (USMART project spec sheet, 2018):
    640 bps raw, messages up to 64 bytes, 463 bps maximum throughput -- a
    64-byte message takes 0.8 s of data and about 1.1 s in all, so 0.3 s
    overhead per transmission. Range default 1000 m (rated > 2 km). Half duplex.
``iridium-sbd``
    Iridium Short Burst Data through a 9602/9603 transceiver (Iridium SBD
    Developer's Guide): mobile-originated (MO, vehicle -> topside) messages of
    up to 340 bytes, mobile-terminated (MT, topside -> vehicle) up to 270
    bytes, one message per SBD session; channel rate 2400 bps. NAL Research
    quotes ~5 s (short) to ~20 s (largest) network latency. Modelled as 2400 bps
    with 8 s session setup (transmitter busy) plus a fixed one-way latency: MO
    6 s, MT 10 s (an MT message waits at the gateway for the vehicle's next
    mailbox check / ring alert). A full MO message then takes ~15 s, an
    effective ~180 bps; a full MT ~19 s, ~115 bps. Full duplex: one SBD
    session carries an MO and an MT message at once.
``lan``
    An unshaped Ethernet/loopback link: 100 Mbit/s, 1 ms latency, 8 KiB frames,
    16 per transmission, no overhead -- for rehearsals where the link should
    not matter.

Loss is 0 and there are no blackouts in every preset: both depend on the site,
so pass them as overrides (``preset("whoi-fsk0", loss_probability=0.2)``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from corobot.link.channel import ChannelConfig
from corobot.link.queues import QueueConfig
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError

DEFAULT_ACOUSTIC_RANGE_M = 1000.0


@dataclass(frozen=True, slots=True)
class Preset:
    name: str
    description: str
    up: ChannelConfig  # vehicle -> topside
    down: ChannelConfig  # topside -> vehicle


def _acoustic(bitrate_bps: float, frame_bytes: int, frames: int, overhead_s: float) -> ChannelConfig:
    return ChannelConfig(
        bitrate_bps=bitrate_bps,
        frame_bytes=frame_bytes,
        frames_per_transmission=frames,
        overhead_s_per_transmission=overhead_s,
        range_m=DEFAULT_ACOUSTIC_RANGE_M,
        half_duplex=True,
    )


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "whoi-fsk0",
            "WHOI Micro-Modem FSK rate 0: 80 bps, 1 x 32 B frames",
            _acoustic(80.0, 32, 1, 3.0),
            _acoustic(80.0, 32, 1, 3.0),
        ),
        Preset(
            "whoi-psk5",
            "WHOI Micro-Modem PSK rate 5: ~5000 bps, 8 x 256 B frames",
            _acoustic(5000.0, 256, 8, 3.0),
            _acoustic(5000.0, 256, 8, 3.0),
        ),
        Preset(
            "nanomodem",
            "Nanomodem v3: 640 bps, 64 B messages",
            _acoustic(640.0, 64, 1, 0.3),
            _acoustic(640.0, 64, 1, 0.3),
        ),
        Preset(
            "iridium-sbd",
            "Iridium SBD (9602/9603): 340 B MO up, 270 B MT down, 2400 bps, tens of s",
            ChannelConfig(
                bitrate_bps=2400.0,
                frame_bytes=340,
                frames_per_transmission=1,
                overhead_s_per_transmission=8.0,
                latency_s=6.0,
            ),
            ChannelConfig(
                bitrate_bps=2400.0,
                frame_bytes=270,
                frames_per_transmission=1,
                overhead_s_per_transmission=8.0,
                latency_s=10.0,
            ),
        ),
        Preset(
            "lan",
            "Unshaped LAN: 100 Mbit/s, 1 ms, 8 KiB frames",
            ChannelConfig(bitrate_bps=100e6, frame_bytes=8192, frames_per_transmission=16, latency_s=0.001),
            ChannelConfig(bitrate_bps=100e6, frame_bytes=8192, frames_per_transmission=16, latency_s=0.001),
        ),
    )
}

_FIELDS = tuple(f.name for f in dataclasses.fields(ChannelConfig))


def preset(name: str, **overrides: Any) -> tuple[ChannelConfig, ChannelConfig]:
    """``(up, down)`` channel configs for preset ``name``, with overrides applied.

    An override ``field=value`` applies to both directions; ``up_field=value``
    or ``down_field=value`` to one. Giving ``latency_s`` clears ``range_m`` and
    vice versa. Values are type-checked (strings from a CLI are accepted) and
    validated; errors are :class:`ConfigError` naming ``<preset>.<dir>.<field>``.
    """
    try:
        base = PRESETS[name]
    except (KeyError, TypeError):
        raise ConfigError("link.preset", f"unknown preset {name!r} (known: {', '.join(PRESETS)})") from None
    shared: dict[str, Any] = {}
    per_dir: dict[str, dict[str, Any]] = {"up": {}, "down": {}}
    for key, value in overrides.items():
        direction, _, field = key.partition("_")
        if direction in per_dir and field in _FIELDS:
            per_dir[direction][field] = value
        elif key in _FIELDS:
            shared[key] = value
        else:
            raise ConfigError(
                f"{name}.{key}", f"unknown setting (known: {', '.join(_FIELDS)}, each optionally prefixed up_ or down_)"
            )
    per_dir = {d: _merge(shared, specific) for d, specific in per_dir.items()}  # specific beats shared
    return (_apply(name, "up", base.up, per_dir["up"]), _apply(name, "down", base.down, per_dir["down"]))


_ALTERNATIVES = {"latency_s": "range_m", "range_m": "latency_s"}


def _merge(shared: dict[str, Any], specific: dict[str, Any]) -> dict[str, Any]:
    """Shared overrides, then one direction's; a direction's latency_s also drops a shared range_m (and v.v.)."""
    merged = dict(shared)
    for key in specific:
        if key in _ALTERNATIVES and specific[key] is not None:
            merged.pop(_ALTERNATIVES[key], None)
    merged.update(specific)
    return merged


def _apply(name: str, direction: str, base: ChannelConfig, changes: dict[str, Any]) -> ChannelConfig:
    data = {f: getattr(base, f) for f in _FIELDS}
    if "latency_s" in changes and changes["latency_s"] is not None:
        data["range_m"] = None
    if "range_m" in changes and changes["range_m"] is not None:
        data["latency_s"] = None
    data.update(changes)
    data = {k: v for k, v in data.items() if v is not None}
    # blackouts are coerced here rather than by build_config, whose fixed-length
    # tuple coercion in shared/config.py swaps value and type (reported upstream).
    blackouts = data.pop("blackouts", ())
    try:
        config = build_config(ChannelConfig, overrides=data)
        config = dataclasses.replace(config, blackouts=_coerce_blackouts(blackouts))
        config.validate()
        return config
    except ConfigError as exc:
        raise ConfigError(f"{name}.{direction}.{exc.field}", exc.problem) from None


def _coerce_blackouts(value: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError("blackouts", f"expected a list of [start_s, end_s], got {value!r}")
    out = []
    for i, interval in enumerate(value):
        if not isinstance(interval, (list, tuple)) or len(interval) != 2:
            raise ConfigError(f"blackouts[{i}]", f"expected [start_s, end_s], got {interval!r}")
        try:
            start, end = (float(x) for x in interval)
        except (TypeError, ValueError):
            raise ConfigError(f"blackouts[{i}]", f"expected two numbers, got {interval!r}") from None
        out.append((start, end))
    return tuple(out)


# Corobot's message classes, one per topic kind (shared.topics.Kind).
# Priorities: hello > command > ack > label > detail_request > status > label_request > refinement
#             > telemetry > heartbeat.
#
# label_request (vehicle -> topside, a ~300 B thumbnail + metadata) is *not*
# reliable. The vehicle learns it arrived when the label comes back, and the
# selector always prefers to ask about its latest view: a retry of a stale
# thumbnail would cost the link 10-40 s at 80 bps and hold back a fresher one.
# So: newest-first, at most 2 queued (the oldest is dropped and reported), a
# TTL of 10 min, and priority growth so telemetry cannot starve it.
#
# label (topside -> vehicle, a few bytes) is what all of this is for: reliable,
# FIFO (the reward model wants every label, in order), long TTL, many retries.
# command is reliable and highest; telemetry and heartbeat are newest-first
# with one slot, since only the latest matters.
#
# ack (the application's Ack message, either way: "the executive got label 17")
# is *not* link-reliable. An end-to-end ack is idempotent and regenerated: if it
# is lost, the sender's own retry resends the original and the receiver acks it
# again (the link dedups the original). Making it reliable would cost an
# ack-of-an-ack on every one and never terminate the argument. It is a few
# bytes and it stops the far side from resending something far larger, so it
# goes just below command, FIFO, with room for a burst.
#
# telemetry, heartbeat and ack are paced to the link (link_share, link/queues.py): each may take at most 5 %,
# 2 % and 10 % of its transmitter's time (acks then batch: at whoi-psk5 the topside acknowledged each
# packet's label requests in a short packet of its own, a third of the medium). Unpaced, the topside's 1 s
# heartbeat took every other slot of an 80 bps
# half-duplex medium and a 300 B thumbnail took 295 s instead of about 100 s (docs/field.md); paced, at
# whoi-fsk0 telemetry goes about every 7 min and heartbeats every 11, on a LAN as often as they are made.
#
# hello (a heartbeat sealed as a hello, link/gateway.py: the run handshake of shared/secure_port.py) is
# the heartbeat class apart: until the two sides know the run the vehicle sends nothing else and no label
# can flow, so a hello waits for no background pace. It is paced to half the transmitter (a side refused
# forever, or a replayed hello, cannot take all of it); the handshake takes one hello each way, then
# heartbeats go compact and paced again. Paced at 2 % like heartbeats, at Iridium the station's answer
# waited up to ~400 s and a 24-step rehearsal got no label. It goes above everything, command included: a
# command sealed for the run cannot be verified before the hello that tells the vehicle the run (at 80 bps a
# START sent right after the station's answer overtook it, was refused as another run's, and waited 227 s
# for its repeat).
#
# status (MissionStatus, vehicle -> topside: the executive changed state) is
# newest-first with two slots (the latest state and the one before it, e.g.
# "aborted" after "running"), above label_request: a state change is what the
# operator must see first, and Telemetry repeats the state anyway, so no acks.
#
# detail_request (topside -> vehicle, "more detail of image 17": ~20 bytes) is
# reliable and FIFO, just below label: it is the operator asking, but a label
# is what the mission learns from. refinement (vehicle -> topside, <= ~1 kB of
# residual image the operator asked for) goes when the link has room: below
# label_request (a fresh question beats more of an old one) and above
# telemetry, whose growth (0.02/s for at most its 30 s TTL) never reaches it.
# It is reliable (a layer builds on the one before: a lost layer would make
# every later one useless) with few retries and one queued per image at a time
# is enough (max_len 4: the operator asks for a few images, not a stream).
DEFAULT_QUEUES: dict[str, QueueConfig] = {
    "command": QueueConfig(
        priority=10.0,
        priority_growth_per_s=0.1,
        ttl_s=600.0,
        order="fifo",
        max_len=16,
        ack_required=True,
        max_retries=10,
    ),
    "label": QueueConfig(
        priority=8.0,
        priority_growth_per_s=0.05,
        ttl_s=3600.0,
        order="fifo",
        max_len=64,
        ack_required=True,
        max_retries=30,
    ),
    "label_request": QueueConfig(
        priority=4.0, priority_growth_per_s=0.05, ttl_s=600.0, order="newest_first", max_len=2, ack_required=False
    ),
    "telemetry": QueueConfig(
        priority=1.0,
        priority_growth_per_s=0.02,
        ttl_s=30.0,
        order="newest_first",
        max_len=1,
        ack_required=False,
        link_share=0.05,
    ),
    "heartbeat": QueueConfig(
        priority=0.5,
        priority_growth_per_s=0.01,
        ttl_s=60.0,
        order="newest_first",
        max_len=1,
        ack_required=False,
        link_share=0.02,
    ),
    "hello": QueueConfig(
        priority=11.0,
        priority_growth_per_s=0.05,
        ttl_s=60.0,
        order="newest_first",
        max_len=1,
        ack_required=False,
        link_share=0.5,
    ),
    "ack": QueueConfig(
        priority=9.0,
        priority_growth_per_s=0.1,
        ttl_s=600.0,
        order="fifo",
        max_len=32,
        ack_required=False,
        link_share=0.1,
    ),
    "status": QueueConfig(
        priority=5.0, priority_growth_per_s=0.05, ttl_s=600.0, order="newest_first", max_len=2, ack_required=False
    ),
    "detail_request": QueueConfig(
        priority=7.0,
        priority_growth_per_s=0.05,
        ttl_s=600.0,
        order="fifo",
        max_len=8,
        ack_required=True,
        max_retries=10,
    ),
    "refinement": QueueConfig(
        priority=3.0, priority_growth_per_s=0.0, ttl_s=1800.0, order="fifo", max_len=4, ack_required=True, max_retries=5
    ),
}


# -- timeouts and repeats that follow the link --------------------------------------------------------------

ENVELOPE_BYTES = 13  # shared/auth.py: every message between the two sides is sealed
SMALL_MESSAGE_BYTES = 60  # a sealed command, label or Ack (about 45 B) with room to spare
THUMBNAIL_OVERHEAD_BYTES = 80  # a LabelRequest's fields and envelope around its JPEG
ACK_LINK_SHARE = 0.1  # DEFAULT_QUEUES["ack"].link_share
LABEL_APPLY_S = 10.0  # the vehicle acknowledges a label when a step applies it (every 2 s by default)


@dataclass(frozen=True, slots=True)
class LinkTiming:
    """Timeouts and repeat periods of the processes that wait on the far side, derived from the link.

    Each round trip below is a pessimistic estimate from the channel alone (see :func:`link_timing`);
    ``benchmarks/bench_split_link.py`` and tests/unit/test_link_presets.py check it against the
    simulated link with the processes' own traffic. Seconds of mission time.
    """

    command_round_trip_s: float  # corobot command -> the vehicle's Ack back
    request_round_trip_s: float  # a label request with its thumbnail -> topside's Ack back
    label_round_trip_s: float  # a label -> the vehicle's Ack back (applied at its next step)
    command_timeout_s: float  # corobot command gives up after this
    command_repeat_s: float  # ... and publishes the command again this often (never while on its way)
    request_ack_timeout_s: float  # the vehicle takes a request as lost (chooses again) after this
    label_resend_s: float  # the station resends an unacknowledged label after this (then doubling)


def _crossing_s(n_bytes: int, tx: ChannelConfig, rx: ChannelConfig) -> float:
    """A message of ``n_bytes`` from ``tx``'s side to the far side, pessimistically.

    Transmissions: the bytes over what a transmission carries after the endpoint's framing (7 B a
    frame at most: header, CRC, fragment record). Each holds the transmitter as
    :func:`link.simulator.transmission_hold_s` says; on a half-duplex medium every one may have to wait
    for one of the far side's (x2). Full duplex adds the latency and, when the receiver is itself an SBD
    modem that fetches mail in a session (Iridium to Iridium), one more session set-up.
    """
    import math

    from corobot.link.simulator import transmission_hold_s

    per_tx = tx.frames_per_transmission * (tx.frame_bytes - 7)
    n_tx = max(1, math.ceil(n_bytes / per_tx))
    hold = transmission_hold_s(tx)
    if tx.half_duplex:
        return 2 * n_tx * hold
    return n_tx * hold + tx.one_way_latency_s + rx.overhead_s_per_transmission


def link_timing(name: str, *, thumbnail_bytes: int = 300, **overrides: Any) -> LinkTiming:
    """:class:`LinkTiming` for preset ``name`` (with :func:`preset`'s ``overrides``).

    A reply may also wait for its side's ack pacing (``link_share`` of the ack class: one transmission's
    hold / 0.1) before it goes. Timeouts are three round trips (at least the old fixed defaults: 30 s,
    300 s), repeats one and a half (at least 2 s), the label resend two (at least 120 s): so at 80 bps
    and over Iridium a START is acknowledged before any repeat, and a request is never chosen again while
    its Ack or label is on its way.
    """
    from corobot.link.simulator import transmission_hold_s

    up, down = preset(name, **overrides)
    small = SMALL_MESSAGE_BYTES
    pace_up = transmission_hold_s(up) / ACK_LINK_SHARE
    pace_down = transmission_hold_s(down) / ACK_LINK_SHARE
    command = _crossing_s(small, down, up) + pace_up + _crossing_s(small, up, down)
    request = (
        _crossing_s(thumbnail_bytes + THUMBNAIL_OVERHEAD_BYTES, up, down) + pace_down + _crossing_s(small, down, up)
    )
    label = _crossing_s(small, down, up) + LABEL_APPLY_S + pace_up + _crossing_s(small, up, down)
    return LinkTiming(
        command_round_trip_s=command,
        request_round_trip_s=request,
        label_round_trip_s=label,
        command_timeout_s=max(30.0, 3 * command),
        command_repeat_s=max(2.0, 1.5 * command),
        request_ack_timeout_s=max(300.0, 2 * request),
        label_resend_s=max(120.0, 2 * label),
    )
