"""RelayCore (sans-IO link relay): timing against the model, kind -> class mapping, garbage, stats."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link.presets import DEFAULT_QUEUES, preset
from corobot.link.relay_core import (
    CLASS_OF_KIND,
    Delivery,
    Expiry,
    Rejected,
    RelayCore,
    StatsReport,
    relay_wire_options,
)
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared import codec, topics
from corobot.shared.clock import FakeClock
from corobot.shared.errors import ConfigError
from corobot.shared.messages import (
    Ack,
    CameraImage,
    CommandKind,
    DetailRequest,
    Heartbeat,
    Label,
    LabelRequest,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Refinement,
    Telemetry,
)

M = "m1"


def label_request(image_id: int = 3, jpeg_bytes: int = 10, mission: str = M) -> LabelRequest:
    return LabelRequest(
        mission_id=mission,
        image_id=image_id,
        stamp_s=1.0,
        north_m=1.0,
        east_m=2.0,
        cell_ix=1,
        cell_iy=2,
        jpeg=b"\xff\xd8" + bytes(jpeg_bytes),
        selector="regret",
    )


def label(image_id: int = 3) -> Label:
    return Label(mission_id=M, image_id=image_id, interesting=True, operator="alice", stamp_s=2.0)


SAMPLES = {
    topics.LABEL_REQUEST: (VEHICLE, label_request()),
    topics.TELEMETRY: (
        VEHICLE,
        Telemetry(
            mission_id=M,
            stamp_s=1.0,
            north_m=0,
            east_m=0,
            depth_m=5,
            heading_rad=0.1,
            mission_step=4,
            reward_collected=1,
            reward_estimated=1.5,
            labels_known=2,
            queries_pending=1,
            queue_depth=0,
            state=MissionState.RUNNING,
            autopilot_ok=True,
        ),
    ),
    topics.STATUS: (VEHICLE, MissionStatus(mission_id=M, stamp_s=1.0, state=MissionState.RUNNING, step=4)),
    topics.LABEL: (TOPSIDE, label()),
    topics.COMMAND: (TOPSIDE, OperatorCommand(mission_id=M, command_id=1, stamp_s=1.0, command=CommandKind.START)),
    topics.ACK: (TOPSIDE, Ack(mission_id=M, acked_type="LabelRequest", acked_id=3, stamp_s=1.0)),
    topics.HEARTBEAT: (VEHICLE, Heartbeat(mission_id=M, node="vehicle", stamp_s=1.0, seq=0)),
    topics.DETAIL_REQUEST: (TOPSIDE, DetailRequest(mission_id=M, image_id=3, layer=1, max_bytes=1000, stamp_s=1.0)),
    topics.REFINEMENT: (
        VEHICLE,
        Refinement(
            mission_id=M,
            image_id=3,
            layer=1,
            stamp_s=2.0,
            width_px=96,
            height_px=96,
            layer_data=b"\xff\xd8" + bytes(600),
        ),
    ),
}


def out_key(side: str, kind) -> str:
    return (topics.vehicle_out if side == VEHICLE else topics.topside_out)(M, kind)


def in_key(side: str, kind) -> str:
    """Where a message *sent by* ``side`` is delivered."""
    return (topics.topside_in if side == VEHICLE else topics.vehicle_in)(M, kind)


def run(core: RelayCore, until: float) -> list:
    """Advance ``core`` event by event (as the shell does, with no lateness) up to ``until``."""
    out = []
    while (t := core.next_deadline()) is not None and t <= until:
        out += core.advance(t)
    out += core.advance(until)
    return out


def deliveries(outputs) -> list[Delivery]:
    return [o for o in outputs if isinstance(o, Delivery)]


def closed_form_one_frame(cfg, payload_len: int, t0: float, *, reliable: bool = False) -> float:
    """One whole message in one frame of the relay's format (link.wire v2, no CRC): the header byte, the record
    type, a 16-bit id only if it needs an ack (an unreliable one is a datagram), the payload to the end."""
    frame = 1 + 1 + (2 if reliable else 0) + payload_len
    assert frame <= cfg.frame_bytes
    return t0 + cfg.overhead_s_per_transmission + frame * 8 / cfg.bitrate_bps + cfg.one_way_latency_s


# -- timing ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["nanomodem", "whoi-psk5", "iridium-sbd", "lan"])
@pytest.mark.parametrize("t0", [0.0, 12.5, 86400.25])
def test_label_request_up_delivered_at_exactly_the_model_time(name, t0):
    up, down = preset(name)
    clock = FakeClock(t0)
    core = RelayCore(up, down, mission_id=M, start_s=clock.now(), stats_period_s=None)
    data = codec.encode(label_request())
    accepted = core.offer(VEHICLE, out_key(VEHICLE, "label_request"), data, clock.now())
    assert accepted and accepted.kind == "label_request" and accepted.n_bytes == len(data)
    expected = closed_form_one_frame(up, len(data), t0)
    got = []
    while not got:
        t = core.next_deadline()
        assert t is not None
        clock.set(t)
        got = deliveries(core.advance(clock.now()))
    [d] = got
    assert d.to_side == TOPSIDE and d.key == topics.topside_in(M, "label_request")
    assert d.payload == data and codec.decode(d.payload) == label_request()
    assert d.delivered_at_s == pytest.approx(expected, abs=1e-9)
    assert clock.now() == d.delivered_at_s  # the core asked to be woken at exactly that instant


def test_round_trip_matches_a_bare_link_simulator():
    """The relay is the LinkSimulator: same pushes at the same times, same delivery times."""
    up, down = preset("whoi-fsk0")  # 32 B frames: the thumbnail is fragmented over several transmissions
    core = RelayCore(up, down, mission_id=M, seed=5, stats_period_s=None)
    sim = LinkSimulator(
        up, down, DEFAULT_QUEUES, seed=5, max_payload_bytes=codec.DEFAULT_MAX_BYTES, **relay_wire_options(M)
    )
    lr = codec.encode(label_request(jpeg_bytes=120))
    core.offer(VEHICLE, out_key(VEHICLE, "label_request"), lr, 3.0)
    sim.push(VEHICLE, "label_request", lr, now=3.0)
    [up_d] = deliveries(run(core, 600.0))
    [(t_up, side, msg)] = [x for x in sim.run_until(600.0)]
    assert side == TOPSIDE and up_d.delivered_at_s == t_up and up_d.payload == msg.payload == lr
    assert t_up > 3.0 + 5 * up.full_transmission_s()  # several 32-byte transmissions at 80 bps
    lb = codec.encode(label())
    core.offer(TOPSIDE, out_key(TOPSIDE, "label"), lb, 700.0)
    sim.push(TOPSIDE, "label", lb, now=700.0)
    [down_d] = deliveries(run(core, 1200.0))
    [(t_down, side, msg)] = [x for x in sim.run_until(1200.0)]
    assert side == VEHICLE and down_d.delivered_at_s == t_down and down_d.payload == lb
    assert down_d.key == topics.vehicle_in(M, "label")
    assert t_down == pytest.approx(closed_form_one_frame(down, len(lb), 700.0, reliable=True))


def test_late_advance_keeps_model_times_and_measures_the_lag():
    up, down = preset("nanomodem")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    data = codec.encode(label())
    core.offer(TOPSIDE, out_key(TOPSIDE, "label"), data, 1.0)
    expected = closed_form_one_frame(down, len(data), 1.0, reliable=True)
    [d] = deliveries(core.advance(expected + 0.25))  # the shell woke 0.25 s late
    assert d.delivered_at_s == pytest.approx(expected)
    lag = core.stats()["directions"]["down"]["delivery_lag_s"]
    assert lag["n"] == 1 and lag["max"] == pytest.approx(0.25) and lag["mean"] == pytest.approx(0.25)


def test_offers_stamped_slightly_out_of_order_are_clamped():
    up, down = preset("lan")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    core.advance(10.0)
    assert core.offer(VEHICLE, out_key(VEHICLE, "label_request"), codec.encode(label_request()), 9.9999)
    assert core.now == 10.0
    assert core.advance(5.0) == []  # no going back either


# -- kind -> class -----------------------------------------------------------------


def test_every_kind_has_a_class_of_the_same_name():
    assert set(CLASS_OF_KIND) == set(topics.Kind)
    assert all(CLASS_OF_KIND[k] == k.value for k in topics.Kind)
    assert set(CLASS_OF_KIND.values()) <= set(DEFAULT_QUEUES)


@pytest.mark.parametrize("kind", list(topics.Kind))
def test_kind_maps_to_its_class_and_comes_out_on_the_other_side(kind):
    side, msg = SAMPLES[kind]
    up, down = preset("whoi-psk5")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    core.advance(0.0)
    accepted = core.offer(side, out_key(side, kind), codec.encode(msg), 0.0)
    assert accepted and accepted.kind == kind.value and accepted.side == side
    [d] = deliveries(run(core, 60.0))
    assert d.kind == kind.value and d.key == in_key(side, kind) and codec.decode(d.payload) == msg
    assert topics.relay_destination(out_key(side, kind)) == d.key
    direction = "up" if side == VEHICLE else "down"
    stats = core.stats()["directions"][direction]
    assert stats["offered"]["by_class"] == {kind.value: {"messages": 1, "bytes": len(codec.encode(msg))}}
    assert stats["delivered"]["by_class"][kind.value]["messages"] == 1


def test_a_heartbeat_sealed_as_a_hello_is_its_own_class_and_arrives_as_a_heartbeat():
    """The run handshake (shared/secure_port.py) rides heartbeats in hello envelopes. Over Iridium a paced
    heartbeat class holds the next one ~50 transmissions (about 400 s): the vehicle's hello right after a
    heartbeat went out must not wait for that, and must come out on the heartbeat key."""
    from corobot.shared import auth

    key = bytes(range(32))
    up, down = preset("iridium-sbd")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    core.advance(0.0)
    beat = codec.encode(SAMPLES[topics.HEARTBEAT][1])
    compact = auth.seal(key, auth.Sender.VEHICLE, 1, beat)
    hello = auth.seal(key, auth.Sender.VEHICLE, 2, beat, hello=bytes(4))
    assert core.offer(VEHICLE, out_key(VEHICLE, topics.HEARTBEAT), compact, 0.0).kind == "heartbeat"
    first = deliveries(run(core, 120.0))
    assert [d.payload for d in first] == [compact]
    accepted = core.offer(VEHICLE, out_key(VEHICLE, topics.HEARTBEAT), hello, 120.0)
    assert accepted.kind == "hello"
    [d] = deliveries(run(core, 240.0))  # paced as a heartbeat it would still wait (2 % of the transmitter)
    assert d.payload == hello and d.key == in_key(VEHICLE, topics.HEARTBEAT)
    again = auth.seal(key, auth.Sender.VEHICLE, 3, beat, hello=bytes(4))  # the first was lost, say
    assert core.offer(VEHICLE, out_key(VEHICLE, topics.HEARTBEAT), again, 240.0).kind == "hello"
    [d] = deliveries(run(core, 300.0))  # and the next hello is paced to half the transmitter, not to 2 %
    assert d.payload == again
    assert core.offer(VEHICLE, out_key(VEHICLE, topics.HEARTBEAT), compact[:-1] + b"\x00", 300.0).kind == "heartbeat"
    assert deliveries(run(core, 420.0)) == []  # the compact heartbeats keep their pace


def test_non_canonical_encoding_is_forwarded_canonically():
    import msgpack

    msg = label()
    raw = msgpack.unpackb(codec.encode(msg))
    bloated = bytes([0x90 | len(raw)]) + b"".join(
        msgpack.packb(v) if not isinstance(v, int) or isinstance(v, bool) else b"\xcf" + v.to_bytes(8, "big")
        for v in raw
    )  # uint64 ints
    assert codec.decode(bloated) == msg and len(bloated) > len(codec.encode(msg))
    up, down = preset("lan")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    accepted = core.offer(TOPSIDE, out_key(TOPSIDE, "label"), bloated, 0.0)
    assert accepted.n_bytes == len(codec.encode(msg))
    [d] = deliveries(run(core, 1.0))
    assert d.payload == codec.encode(msg)


# -- garbage -----------------------------------------------------------------------


GARBAGE = [
    ("undecodable", VEHICLE, out_key(VEHICLE, "label_request"), b"\x00\xffnot msgpack"),
    ("undecodable", TOPSIDE, out_key(TOPSIDE, "label"), b""),
    ("wrong_kind", TOPSIDE, out_key(TOPSIDE, "command"), codec.encode(label())),
    (
        "wrong_mission",
        VEHICLE,
        topics.vehicle_out("other", "label_request"),
        codec.encode(label_request(mission="other")),
    ),
    ("wrong_mission", VEHICLE, out_key(VEHICLE, "label_request"), codec.encode(label_request(mission="other"))),
    ("wrong_side", TOPSIDE, out_key(VEHICLE, "label_request"), codec.encode(label_request())),
    ("bad_key", VEHICLE, f"corobot/{M}/vehicle/out/label", codec.encode(label())),  # label never goes up
    ("bad_key", TOPSIDE, f"corobot/{M}/topside/in/label", codec.encode(label())),
    ("bad_key", VEHICLE, "something/else", codec.encode(label())),
    (
        "not_cross_link",
        VEHICLE,
        out_key(VEHICLE, "telemetry"),
        codec.encode(
            CameraImage(
                mission_id=M,
                image_id=1,
                stamp_s=0.0,
                north_m=0,
                east_m=0,
                depth_m=0,
                heading_rad=0,
                width_px=1,
                height_px=1,
                rgb=b"\x00\x00\x00",
            )
        ),
    ),
]


@pytest.mark.parametrize("reason,side,key,payload", GARBAGE)
def test_garbage_is_rejected_counted_and_costs_no_airtime(reason, side, key, payload):
    up, down = preset("nanomodem")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    result = core.offer(side, key, payload, 1.0)
    assert isinstance(result, Rejected) and not result
    assert result.reason == reason and result.detail
    assert run(core, 100.0) == []
    stats = core.stats()
    assert stats["rejected"][side] == {"total": 1, "by_reason": {reason: 1}}
    assert stats["malformed_received"] == 1
    assert all(d["sent"]["transmissions"] == 0 and d["queued"] == 0 for d in stats["directions"].values())


def test_too_large_for_the_endpoint_is_rejected():
    up, down = preset("lan")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None, max_payload_bytes=100)
    r = core.offer(VEHICLE, out_key(VEHICLE, "label_request"), codec.encode(label_request(jpeg_bytes=200)), 0.0)
    assert r.reason == "too_large" and "max_payload_bytes" in r.detail


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=300), kind=st.sampled_from(sorted(topics.VEHICLE_TO_TOPSIDE)))
def test_random_bytes_never_raise_and_never_reach_the_link(payload, kind):
    up, down = preset("nanomodem")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    result = core.offer(VEHICLE, out_key(VEHICLE, kind), payload, 0.0)
    if isinstance(result, Rejected):
        assert core.sim.endpoint(VEHICLE).queued() == 0
        assert core.sim.link.up.stats.transmissions == 0


def test_garbage_between_good_messages_changes_nothing_for_them():
    up, down = preset("nanomodem")
    clean = RelayCore(up, down, mission_id=M, stats_period_s=None)
    dirty = RelayCore(up, down, mission_id=M, stats_period_s=None)
    good = codec.encode(label_request())
    clean.offer(VEHICLE, out_key(VEHICLE, "label_request"), good, 0.0)
    for _, side, key, payload in GARBAGE:
        dirty.offer(side, key, payload, 0.0)
    dirty.offer(VEHICLE, out_key(VEHICLE, "label_request"), good, 0.0)
    for _, side, key, payload in GARBAGE:
        dirty.offer(side, key, payload, 0.0)
    a, b = deliveries(run(clean, 50.0)), deliveries(run(dirty, 50.0))
    assert a == b and len(a) == 1


# -- stats -------------------------------------------------------------------------


def test_stats_content_after_a_round_trip():
    up, down = preset("nanomodem")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None, preset_name="nanomodem")
    lr = codec.encode(label_request(jpeg_bytes=100))  # > one 64 B frame: fragmented
    core.offer(VEHICLE, out_key(VEHICLE, "label_request"), lr, 0.0)
    [d_up] = deliveries(run(core, 30.0))
    lb = codec.encode(label())
    core.offer(TOPSIDE, out_key(TOPSIDE, "label"), lb, d_up.delivered_at_s + 30.0)  # 30 s thinking
    [d_down] = deliveries(run(core, 100.0))
    s = core.stats()
    json.dumps(s, allow_nan=False)
    assert s["mission_id"] == M and s["preset"] == "nanomodem" and s["time_s"] == 100.0
    assert s["elapsed_s"] == 100.0 and s["half_duplex"] is True and s["final"] is False
    upd, downd = s["directions"]["up"], s["directions"]["down"]
    assert upd["from"] == VEHICLE and upd["to"] == TOPSIDE and downd["from"] == TOPSIDE
    assert upd["offered"] == {
        "messages": 1,
        "bytes": len(lr),
        "by_class": {"label_request": {"messages": 1, "bytes": len(lr)}},
    }
    assert upd["delivered"]["messages"] == 1 and upd["delivered"]["bytes"] == len(lr)
    # three 64 B frames of thumbnail fragments, then one carrying the vehicle's link ack of the label
    assert upd["sent"]["transmissions"] == 4 and upd["sent"]["payload_bytes"] == len(lr)
    assert upd["sent"]["messages_unreliable"] == 1
    assert downd["sent"]["messages_acked"] == 1 and downd["sent"]["acked_by_class"] == {"label": 1}
    assert downd["delivered"]["by_class"] == {"label": {"messages": 1, "bytes": len(lb)}}
    airtime = core.sim.link.up.stats.airtime_s
    assert upd["airtime_s"] == airtime and upd["utilisation"] == pytest.approx(airtime / 100.0)
    assert airtime == pytest.approx(
        upd["sent"]["transmissions"] * up.overhead_s_per_transmission + upd["sent"]["bytes"] * 8 / up.bitrate_bps
    )
    busy = core.sim.link.up.stats.occupied_s + core.sim.link.down.stats.occupied_s
    assert s["medium_utilisation"] == pytest.approx(busy / 100.0)
    assert upd["queue_depth"] == {c: 0 for c in sorted(DEFAULT_QUEUES)} and upd["queued"] == 0
    assert upd["drops"] == {"overflow": 0, "ttl": 0, "retries": 0} and upd["expired_by_class"] == {}
    assert upd["retransmissions"] == 0 and upd["frames_lost"] == {"random": 0, "blackout": 0}
    assert s["rejected"] == {VEHICLE: {"total": 0, "by_reason": {}}, TOPSIDE: {"total": 0, "by_reason": {}}}


def test_expiries_are_reported_by_class_and_reason():
    # a blackout from t=1: the first thumbnail goes at once (and is lost: its last bit would arrive
    # in the blackout), the next three compete for two slots (max_len 2: the oldest is pushed out),
    # and telemetry's 30 s TTL runs out while everything waits
    up, down = preset("nanomodem", blackouts=[[1.0, 1000.0]])
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    key = out_key(VEHICLE, "label_request")
    for i in range(4):
        core.offer(VEHICLE, key, codec.encode(label_request(image_id=i)), 0.0)
    core.offer(VEHICLE, out_key(VEHICLE, "telemetry"), codec.encode(SAMPLES[topics.TELEMETRY][1]), 0.5)
    depth = core.stats(0.5)["directions"]["up"]["queue_depth"]
    assert depth["label_request"] == 2 and depth["telemetry"] == 1
    outputs = run(core, 100.0)
    expiries = [o for o in outputs if isinstance(o, Expiry)]
    assert {(e.side, e.kind, e.reason) for e in expiries} == {
        (VEHICLE, "label_request", "overflow"),
        (VEHICLE, "telemetry", "ttl"),
    }
    ttl = next(e for e in expiries if e.reason == "ttl")
    assert ttl.at_s == pytest.approx(30.5)
    upd = core.stats()["directions"]["up"]
    assert upd["expired_by_class"] == {"label_request": {"overflow": 1}, "telemetry": {"ttl": 1}}
    assert upd["drops"] == {"overflow": 1, "ttl": 1, "retries": 0}
    assert upd["frames_lost"] == {"random": 0, "blackout": 1}
    assert upd["queue_depth"]["label_request"] == 2  # waiting for the blackout to end


def test_periodic_stats_reports_on_the_mission_time_grid():
    up, down = preset("lan")
    core = RelayCore(up, down, mission_id=M, start_s=100.0, stats_period_s=5.0)
    assert core.next_deadline() == 100.0
    times = []
    while (t := core.next_deadline()) is not None and t <= 121.0:
        times += [o.at_s for o in core.advance(t) if isinstance(o, StatsReport)]
    assert times == [100.0, 105.0, 110.0, 115.0, 120.0]
    # a late wake-up skips the missed reports rather than bursting them
    reports = [o for o in core.advance(137.0) if isinstance(o, StatsReport)]
    assert [r.at_s for r in reports] == [137.0]
    assert core.next_deadline() == 140.0
    assert reports[0].key == topics.link_stats(M)
    assert json.loads(reports[0].payload) == reports[0].stats


def test_final_report_and_extra_fields():
    up, down = preset("lan")
    core = RelayCore(up, down, mission_id=M, stats_period_s=None)
    r = core.report(3.0, final=True, extra={"time_scale": 10.0})
    assert r.stats["final"] is True and r.stats["time_scale"] == 10.0 and r.at_s == 3.0
    assert math.isfinite(json.loads(r.payload)["elapsed_s"])


def test_config_errors_name_the_field():
    up, down = preset("lan")
    with pytest.raises(ConfigError) as info:
        RelayCore(up, down, {"label": DEFAULT_QUEUES["label"]}, mission_id=M)
    assert info.value.field == "queues" and "label_request" in info.value.problem
    with pytest.raises(ConfigError) as info:
        RelayCore(up, down, mission_id="bad/mission")
    assert info.value.field == "mission_id"
    with pytest.raises(ConfigError) as info:
        RelayCore(up, down, mission_id=M, stats_period_s=0.0)
    assert info.value.field == "stats_period_s"


# -- config: preset <- TOML <- flags ---------------------------------------------------


def _cli_args(*argv: str):
    import argparse

    from corobot.link import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return cli, parser.parse_args(list(argv))


ENDPOINTS = dict(vehicle_listen=["tcp/127.0.0.1:7000"], topside_listen=["tcp/127.0.0.1:7001"])


def test_toml_overrides_preset_and_flags_override_toml(tmp_path):
    from corobot.link.relay_config import load_config

    path = tmp_path / "link.toml"
    path.write_text(
        'preset = "nanomodem"\nmission = "dive7"\ntime_scale = 10\nstats_period_s = 2.5\n'
        'vehicle_listen = ["tcp/127.0.0.1:7000"]\ntopside_connect = ["tcp/10.0.0.2:7448"]\n'
        "[link]\nloss_probability = 0.1\nblackouts = [[600.0, 660.0]]\n"
        "[up]\nrange_m = 2500.0\n[queues.label_request]\nmax_len = 4\n"
    )
    c = load_config(str(path))
    assert c.preset == "nanomodem" and c.mission_id == "dive7" and c.time_scale == 10.0
    assert c.stats_period_s == 2.5 and c.topside_connect == ("tcp/10.0.0.2:7448",)
    assert c.up.range_m == 2500.0 and c.down.range_m == 1000.0 and c.up.bitrate_bps == 640.0
    assert c.up.loss_probability == c.down.loss_probability == 0.1
    assert c.up.blackouts == c.down.blackouts == ((600.0, 660.0),)
    assert c.queues["label_request"].max_len == 4 and c.queues["label_request"].order == "newest_first"
    # a both-direction latency flag replaces the file's per-direction range; a per-direction flag beats it
    c = load_config(str(path), channel={"latency_s": 2.0, "down_latency_s": 5.0}, time_scale=3.0)
    assert c.up.latency_s == 2.0 and c.up.range_m is None and c.down.latency_s == 5.0 and c.time_scale == 3.0


def test_every_channel_field_has_flags_for_both_and_each_direction():
    import dataclasses

    from corobot.link.channel import ChannelConfig

    cli, args = _cli_args(
        "--bitrate-bps",
        "100",
        "--up-frame-bytes",
        "40",
        "--down-latency-s",
        "4",
        "--range-m",
        "3000",
        "--loss",
        "0.2",
        "--no-half-duplex",
        "--overhead-s",
        "1",
        "--blackout",
        "10:20",
        "--blackout",
        "30:40",
        "--down-blackout",
        "50:60",
        "--frames-per-transmission",
        "2",
        "--sound-speed-m-per-s",
        "1480",
        "--up-channel-seed",
        "9",
        "--preset",
        "whoi-fsk0",
        "--vehicle-listen",
        "tcp/127.0.0.1:7000",
        "--topside-connect",
        "tcp/127.0.0.1:7001",
        "--mission",
        "m2",
        "--seed",
        "4",
    )
    overrides = cli.channel_overrides(args)
    covered = {k.removeprefix("up_").removeprefix("down_") for k in overrides}
    assert covered == {f.name for f in dataclasses.fields(ChannelConfig)}
    c = cli.config_from_args(args)
    assert c.up.bitrate_bps == c.down.bitrate_bps == 100.0 and c.up.frame_bytes == 40 and c.down.frame_bytes == 32
    assert c.up.range_m == 3000.0 and c.down.latency_s == 4.0 and c.down.range_m is None
    assert c.up.loss_probability == 0.2 and not c.up.half_duplex and not c.down.half_duplex
    assert c.up.blackouts == ((10.0, 20.0), (30.0, 40.0)) and c.down.blackouts == ((50.0, 60.0),)
    assert c.up.overhead_s_per_transmission == 1.0 and c.up.frames_per_transmission == 2
    assert c.up.sound_speed_m_per_s == 1480.0 and c.up.seed == 9 and c.seed == 4 and c.mission_id == "m2"


@pytest.mark.parametrize(
    "argv,field",
    [
        (["--preset", "nope"], "preset"),
        (["--up-bitrate-bps", "-3"], "whoi-fsk0.up.bitrate_bps"),
        (["--loss", "1.5"], "whoi-fsk0.up.loss_probability"),
        (["--vehicle-listen", "nonsense"], "vehicle_listen"),
    ],
)
def test_bad_flags_name_the_field(argv, field):
    cli, args = _cli_args(*argv, "--vehicle-listen", "tcp/127.0.0.1:1", "--topside-listen", "tcp/127.0.0.1:2")
    with pytest.raises(ConfigError) as info:
        cli.config_from_args(args)
    assert info.value.field == field
    if field == "preset":
        assert "whoi-fsk0" in info.value.problem and "iridium-sbd" in info.value.problem


@pytest.mark.parametrize(
    "argv, message",
    [(["--time-scale", s], "argument --time-scale: must be a finite number") for s in ("0", "inf", "nan", "-1")]
    + [(["--mission", "a/b"], "argument --mission: expected 1-32 chars")],
)
def test_a_bad_time_scale_or_mission_is_refused_by_the_parser_naming_the_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        _cli_args(*argv, "--vehicle-listen", "tcp/127.0.0.1:1", "--topside-listen", "tcp/127.0.0.1:2")
    assert stop.value.code == 2
    assert message in capsys.readouterr().err


def test_missing_endpoints_and_bad_toml_name_the_field(tmp_path):
    from corobot.link.relay_config import load_config

    with pytest.raises(ConfigError) as info:
        load_config(topside_listen=["tcp/127.0.0.1:1"])
    assert info.value.field == "vehicle_listen"
    for text, field in [
        ("[up]\nrange = 3\n", "up.range"),
        ("[queues.label]\nmax_len = 0\n", "queues.label.max_len"),
        ("[queues.bogus]\nmax_len = 1\n", "queues.bogus"),
        ('time_scale = "fast"\n', "time_scale"),
    ]:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        with pytest.raises(ConfigError) as info:
            load_config(str(path), **ENDPOINTS)
        assert info.value.field == field, text


# -- restarts: one mission time, counters that add up ------------------------------


def _round_trip(core: RelayCore, t0: float, image_id: int) -> tuple[int, int]:
    lr, lb = codec.encode(label_request(image_id=image_id, jpeg_bytes=100)), codec.encode(label(image_id))
    core.offer(VEHICLE, out_key(VEHICLE, "label_request"), lr, t0)
    [d_up] = deliveries(run(core, t0 + 30.0))
    core.offer(TOPSIDE, out_key(TOPSIDE, "label"), lb, d_up.delivered_at_s + 1.0)
    [_] = deliveries(run(core, t0 + 100.0))
    return len(lr), len(lb)


def test_counters_add_up_across_a_restart_and_blackouts_keep_their_mission_times():
    up, down = preset("nanomodem", blackouts=[[120.0, 130.0]])
    first = RelayCore(up, down, mission_id=M, stats_period_s=None, preset_name="nanomodem")
    n_lr, n_lb = _round_trip(first, 0.0, 1)
    s1 = first.report(100.0, final=True, extra={"time_scale": 10.0, "wall_elapsed_s": 10.0, "callback_errors": 1})
    air1 = s1.stats["directions"]["up"]["airtime_s"]
    # the relay restarts at mission time 110 (its clock resumed), with the last stats saved
    again = RelayCore(
        up,
        down,
        mission_id=M,
        stats_period_s=None,
        preset_name="nanomodem",
        start_s=110.0,
        mission_start_s=0.0,
        base_stats=json.loads(s1.payload),
    )
    again.offer(VEHICLE, out_key(VEHICLE, "label_request"), codec.encode(label_request(image_id=2)), 121.0)
    [d] = deliveries(run(again, 200.0))
    assert d.delivered_at_s > 130.0  # the blackout [120, 130) of mission time still holds after the restart
    s = again.report(210.0, extra={"time_scale": 10.0, "wall_elapsed_s": 10.0, "callback_errors": 0}).stats
    upd, downd = s["directions"]["up"], s["directions"]["down"]
    assert s["elapsed_s"] == 210.0 and s["restarts"] == 1 and s["time_s"] == 210.0
    assert upd["offered"]["messages"] == 2 and upd["delivered"]["messages"] == 2
    assert upd["offered"]["bytes"] == n_lr + len(codec.encode(label_request(image_id=2)))
    assert downd["offered"]["by_class"] == {"label": {"messages": 1, "bytes": n_lb}}  # seen before the restart only
    air2 = again.sim.link.up.stats.airtime_s
    assert upd["airtime_s"] == pytest.approx(air1 + air2)
    assert upd["utilisation"] == pytest.approx((air1 + air2) / 210.0)
    assert upd["delivery_lag_s"]["n"] == 2 and upd["queued"] == 0
    assert s["time_scale"] == 10.0 and s["wall_elapsed_s"] == 20.0 and s["callback_errors"] == 1
    assert 0.0 < s["medium_utilisation"] < 1.0
    json.dumps(s, allow_nan=False)


@pytest.mark.parametrize("down", [False, True])
def test_a_blackout_added_while_running_defers_both_directions_to_its_end(down):
    """RelayCore.add_blackout (the relay's --blackout-on-signal): offered inside it, delivered at exactly
    the closed-form time counted from its end, whichever way the message goes."""
    up_cfg, down_cfg = preset("nanomodem")
    core = RelayCore(up_cfg, down_cfg, mission_id=M, start_s=0.0, stats_period_s=None)
    core.add_blackout(10.0, 25.0)
    side, msg, cfg = (TOPSIDE, label(), down_cfg) if down else (VEHICLE, label_request(), up_cfg)
    data = codec.encode(msg)
    assert core.offer(side, out_key(side, topics.kind_of(msg)), data, 12.0)
    [d] = deliveries(run(core, 100.0))
    assert d.delivered_at_s == pytest.approx(closed_form_one_frame(cfg, len(data), 25.0, reliable=down), abs=1e-9)
    with pytest.raises(ValueError, match="start_s < end_s"):
        core.add_blackout(5.0, 5.0)
