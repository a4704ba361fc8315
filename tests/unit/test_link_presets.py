"""The presets table: device numbers, overrides, default queues, and each preset end to end."""

from __future__ import annotations

import pytest

from corobot.link.channel import ChannelConfig
from corobot.link.endpoint import Acked, Endpoint
from corobot.link.presets import DEFAULT_QUEUES, PRESETS, preset
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared.errors import ConfigError

ACOUSTIC = ("whoi-fsk0", "whoi-psk5", "nanomodem")


def test_table_is_consistent():
    assert set(PRESETS) == {"whoi-fsk0", "whoi-psk5", "nanomodem", "iridium-sbd", "lan"}
    for name, p in PRESETS.items():
        assert p.name == name and p.description
        for config in (p.up, p.down):
            assert isinstance(config, ChannelConfig)
            config.validate()
            assert config.loss_probability == 0.0 and config.blackouts == ()
        assert p.up.half_duplex == p.down.half_duplex
        assert preset(name) == (p.up, p.down)


@pytest.mark.parametrize(
    "name, bitrate, frame, frames",
    [
        ("whoi-fsk0", 80.0, 32, 1),
        ("whoi-psk5", 5000.0, 256, 8),
        ("nanomodem", 640.0, 64, 1),
    ],
)
def test_acoustic_presets_match_devices(name, bitrate, frame, frames):
    up, down = preset(name)
    for c in (up, down):
        assert (c.bitrate_bps, c.frame_bytes, c.frames_per_transmission) == (bitrate, frame, frames)
        assert c.half_duplex
        assert c.range_m == 1000.0 and c.one_way_latency_s == pytest.approx(1000.0 / 1500.0)
        assert c.overhead_s_per_transmission > 0


def test_iridium_mo_mt_sizes_and_latency():
    up, down = preset("iridium-sbd")
    assert (up.frame_bytes, down.frame_bytes) == (340, 270)
    for c in (up, down):
        # a full message takes seconds to tens of seconds end to end
        assert 5.0 <= c.full_transmission_s() <= 30.0
        effective_bps = c.packet_bytes * 8 / c.full_transmission_s()
        assert 50.0 < effective_bps < 400.0


def test_lan_is_fast():
    up, down = preset("lan")
    assert up.one_way_latency_s == 0.001 and up.bitrate_bps >= 1e7 and up.frame_bytes >= 1500
    assert not up.half_duplex


def test_unknown_preset_lists_known():
    with pytest.raises(ConfigError) as info:
        preset("tin-can")
    assert "whoi-fsk0" in str(info.value) and "iridium-sbd" in str(info.value)


def test_overrides_both_and_one_direction():
    up, down = preset("whoi-fsk0", range_m=3000.0, up_loss_probability=0.25, seed="7")
    assert up.one_way_latency_s == pytest.approx(2.0) and down.one_way_latency_s == pytest.approx(2.0)
    assert (up.loss_probability, down.loss_probability) == (0.25, 0.0)
    assert up.seed == 7  # strings from a CLI are coerced


def test_direction_specific_override_beats_shared():
    up, down = preset("nanomodem", down_bitrate_bps=100.0, bitrate_bps=200.0)
    assert (up.bitrate_bps, down.bitrate_bps) == (200.0, 100.0)


def test_latency_override_replaces_range():
    up, _ = preset("whoi-psk5", latency_s=0.1)
    assert up.range_m is None and up.one_way_latency_s == 0.1
    up, _ = preset("iridium-sbd", range_m=1500.0)
    assert up.latency_s is None and up.one_way_latency_s == 1.0


def test_blackouts_override():
    up, _ = preset("whoi-fsk0", blackouts=[[10, 20]])
    assert up.blackouts == ((10.0, 20.0),)


@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(bogus=1), "whoi-fsk0.bogus"),
        (dict(up_bogus=1), "whoi-fsk0.up_bogus"),
        (dict(bitrate_bps=-1.0), "whoi-fsk0.up.bitrate_bps"),
        (dict(down_loss_probability=2.0), "whoi-fsk0.down.loss_probability"),
        (dict(frame_bytes="big"), "whoi-fsk0.up.frame_bytes"),
        (dict(blackouts=[[20, 10]]), "whoi-fsk0.up.blackouts[0]"),
        (dict(up_blackouts=[["a", 1]]), "whoi-fsk0.up.blackouts[0]"),
    ],
)
def test_bad_overrides_name_the_field(overrides, field):
    with pytest.raises(ConfigError) as info:
        preset("whoi-fsk0", **overrides)
    assert info.value.field == field


def test_default_queues():
    assert set(DEFAULT_QUEUES) == {
        "label_request",
        "label",
        "command",
        "telemetry",
        "heartbeat",
        "hello",
        "ack",
        "status",
        "detail_request",
        "refinement",
    }
    for name, q in DEFAULT_QUEUES.items():
        q.validate(name + ".")
    # command is the highest but for the run handshake's hello, which makes a command verifiable at all
    assert DEFAULT_QUEUES["command"].priority == max(q.priority for n, q in DEFAULT_QUEUES.items() if n != "hello")
    assert DEFAULT_QUEUES["hello"].priority > DEFAULT_QUEUES["command"].priority
    assert DEFAULT_QUEUES["command"].ack_required and DEFAULT_QUEUES["label"].ack_required
    assert DEFAULT_QUEUES["label"].order == "fifo"
    assert DEFAULT_QUEUES["label_request"].order == "newest_first"
    assert DEFAULT_QUEUES["telemetry"].max_len == 1 and DEFAULT_QUEUES["telemetry"].order == "newest_first"
    assert DEFAULT_QUEUES["telemetry"].priority < DEFAULT_QUEUES["label_request"].priority
    assert DEFAULT_QUEUES["telemetry"].ttl_s is not None


def _max_effective(q) -> float:
    """The highest effective priority a queued message of class ``q`` can reach before its TTL."""
    return q.priority + q.priority_growth_per_s * (q.ttl_s if q.ttl_s is not None else float("inf"))


def test_refinement_goes_below_labels_and_above_telemetry_whatever_the_wait():
    Q = DEFAULT_QUEUES
    # below labels (and the operator's own questions) however long it waits; never overtaken by telemetry
    assert _max_effective(Q["refinement"]) < Q["label"].priority
    assert _max_effective(Q["refinement"]) < Q["label_request"].priority
    assert _max_effective(Q["telemetry"]) < Q["refinement"].priority
    assert _max_effective(Q["heartbeat"]) < Q["refinement"].priority
    # the request for more detail: reliable, below labels
    assert Q["detail_request"].ack_required and Q["refinement"].ack_required
    assert Q["detail_request"].priority < Q["label"].priority


def test_refinement_waits_for_the_label_request_and_beats_telemetry_on_the_wire():
    """Offered together on a slow link, the vehicle's messages arrive: label request, refinement, telemetry."""
    up, down = preset("whoi-fsk0")
    sim = LinkSimulator(up, down, DEFAULT_QUEUES, seed=3)
    sim.push(VEHICLE, "telemetry", bytes(40), now=0.0)
    sim.push(VEHICLE, "refinement", bytes(200), now=0.0)
    sim.push(VEHICLE, "label_request", bytes(200), now=0.0)
    first = {}
    while (t := sim.next_deadline()) is not None and t < 600.0 and len(first) < 3:
        for t_arrive, side, msg in sim.run_until(t):
            first.setdefault(msg.msg_class, t_arrive)
    # at 80 bps the refinement's ~8 frames outlast telemetry's 30 s TTL: telemetry waits, then expires
    assert {"label_request", "refinement"} <= set(first), first
    assert first["label_request"] < first["refinement"] < first.get("telemetry", float("inf")), first


@pytest.mark.parametrize("name", list(PRESETS))
def test_label_round_trip_on_every_preset(name):
    """A 300-byte thumbnail up, a 10-byte label back, acked: within a bound derived from the preset."""
    up, down = preset(name)
    sim = LinkSimulator(up, down, DEFAULT_QUEUES, seed=1)
    sim.push(VEHICLE, "label_request", bytes(300), now=0.0)
    arrivals = {}
    while (t := sim.next_deadline()) is not None and t < 3600.0:
        for t_arrive, side, msg in sim.run_until(t):
            arrivals[msg.msg_class] = t_arrive
            if side == TOPSIDE:
                sim.push(TOPSIDE, "label", bytes(10), now=t_arrive)
    assert set(arrivals) == {"label_request", "label"}
    n_up = -(-300 // (up.frame_bytes - 6)) // up.frames_per_transmission + 1  # transmissions, generously
    assert arrivals["label_request"] <= n_up * up.full_transmission_s() + 1e-9
    assert arrivals["label"] - arrivals["label_request"] <= down.full_transmission_s() + 1e-9
    assert any(isinstance(e, Acked) for _, _, e in sim.events())


@pytest.mark.parametrize("name", ACOUSTIC)
def test_default_queues_fit_every_acoustic_frame(name):
    up, down = preset(name)
    for c in (up, down):
        Endpoint(
            DEFAULT_QUEUES,
            frame_bytes=c.frame_bytes,
            frames_per_transmission=c.frames_per_transmission,
            node_id=1,
            default_retry_timeout_s=60.0,
        )


# -- timeouts and repeats that follow the link (link_timing) ----------------------------------------------


def _busy_split_link(name, driver):
    """Both split-link halves over emulated modems with the processes' own traffic, every message sealed:
    vehicle telemetry every 10 s and heartbeat every 5 s, topside heartbeat every second, a label request
    with a 300 B thumbnail one after another; topside acks each request, the vehicle each command at once.
    Returns (command round trips, request -> Ack round trips), mission seconds."""
    import heapq

    from corobot.link.presets import preset
    from corobot.shared import auth, codec, topics
    from corobot.shared.messages import (
        Ack,
        CommandKind,
        Heartbeat,
        LabelRequest,
        MissionState,
        OperatorCommand,
        Telemetry,
        ack_for,
    )
    from corobot.sim.modems.water import SimulatedSplitLink

    m, key, count = "t", bytes(range(32)), {"vehicle": 0, "topside": 0}

    def seal(side, msg):
        count[side] += 1
        sender = auth.Sender.VEHICLE if side == "vehicle" else auth.Sender.TOPSIDE
        return auth.seal(key, int(sender), count[side], codec.encode(msg))

    def request(i, t):
        return LabelRequest(
            mission_id=m,
            image_id=i,
            stamp_s=t,
            north_m=1.0,
            east_m=2.0,
            cell_ix=1,
            cell_iy=2,
            jpeg=b"\xff\xd8" + bytes(298),
            selector="regret",
            utility=0.25,
        )

    sent, commands, requests, pending = {}, [], [], []

    def on_delivery(t, d):
        msg = codec.decode(auth.peel(d.payload))
        if isinstance(msg, LabelRequest):
            pending.append(t)
            return [("topside", topics.topside_out(m, "ack"), seal("topside", ack_for(msg, stamp_s=t)))]
        if isinstance(msg, OperatorCommand):
            return [("vehicle", topics.vehicle_out(m, "ack"), seal("vehicle", ack_for(msg, stamp_s=t)))]
        if isinstance(msg, Ack):
            kind = "command" if msg.acked_type == "OperatorCommand" else "request"
            (commands if kind == "command" else requests).append(t - sent.pop((kind, msg.acked_id)))
        return []

    up, down = preset(name)
    link = SimulatedSplitLink(driver, up, down, mission_id=m, seed=2, on_delivery=on_delivery)
    events = [
        (0.0, "telemetry"),
        (0.0, "vehicle_hb"),
        (0.0, "topside_hb"),
        (0.0, "request"),
        *((300.0 + 700.0 * k, "command") for k in range(4)),
    ]
    heapq.heapify(events)
    seq = 0
    while events and events[0][0] <= 3000.0:
        t, what = heapq.heappop(events)
        link.run_until(t)
        seq += 1
        if what == "telemetry":
            link.offer(
                "vehicle",
                topics.vehicle_out(m, "telemetry"),
                seal(
                    "vehicle",
                    Telemetry(
                        mission_id=m,
                        stamp_s=t,
                        north_m=1.0,
                        east_m=2.0,
                        depth_m=3.0,
                        heading_rad=0.5,
                        mission_step=seq,
                        reward_collected=1,
                        reward_estimated=1.5,
                        labels_known=2,
                        queries_pending=1,
                        queue_depth=0,
                        state=MissionState.RUNNING,
                        autopilot_ok=True,
                    ),
                ),
                t,
            )
            heapq.heappush(events, (t + 10.0, what))
        elif what.endswith("_hb"):
            side = what.split("_")[0]
            key_of = topics.vehicle_out if side == "vehicle" else topics.topside_out
            link.offer(
                side, key_of(m, "heartbeat"), seal(side, Heartbeat(mission_id=m, node=side, stamp_s=t, seq=seq)), t
            )
            heapq.heappush(events, (t + (5.0 if side == "vehicle" else 1.0), what))
        elif what == "request":
            sent[("request", seq)] = t
            link.offer("vehicle", topics.vehicle_out(m, "label_request"), seal("vehicle", request(seq, t)), t)
        elif what == "command":
            sent[("command", seq)] = t
            link.offer(
                "topside",
                topics.topside_out(m, "command"),
                seal("topside", OperatorCommand(mission_id=m, command_id=seq, stamp_s=t, command=CommandKind.START)),
                t,
            )
        while pending:
            heapq.heappush(events, (max(pending.pop(0), link.now) + 2.0, "request"))  # the next step's request
    return commands, requests


@pytest.mark.parametrize("name,driver", [("whoi-fsk0", "micromodem"), ("iridium-sbd", "iridium")])
def test_link_timing_outlasts_the_round_trips_of_a_busy_split_link(name, driver):
    """At 80 bps and over Iridium, with the mission's own traffic: every command's Ack comes back before the
    command would be published again (so a START is acknowledged first time, no duplicates cross the water),
    and every request's Ack before the vehicle would take it as lost and choose again. The old fixed values
    (a 2 s repeat, a 30 s timeout) fail this at both presets."""
    from corobot.link.presets import link_timing

    timing = link_timing(name)
    commands, requests = _busy_split_link(name, driver)
    assert len(commands) == 4 and len(requests) >= 5, (commands, requests)
    assert max(commands) < timing.command_repeat_s < timing.command_timeout_s, (commands, timing)
    assert max(requests) < timing.request_ack_timeout_s, (requests, timing)
    assert max(commands) > 30.0  # what `corobot command`'s fixed 30 s timeout and 2 s repeat got wrong


def test_link_timing_hand_computed_at_fsk0():
    """whoi-fsk0: a transmission holds the medium 3 + 32 x 8 / 80 + 1000 / 1500 = 6.8667 s; 60 B need
    ceil(60 / 25) = 3 transmissions, x2 for the far side's turns: 41.2 s each way; the reply may wait
    out the ack pacing, 6.8667 / 0.1 = 68.67 s. Command round trip 151.1 s: timeout 453.2 s, repeat 226.6 s."""
    from corobot.link.presets import link_timing

    t = link_timing("whoi-fsk0")
    hold = 3 + 32 * 8 / 80 + 1000 / 1500
    assert t.command_round_trip_s == pytest.approx(2 * 3 * hold * 2 + hold / 0.1)
    assert (t.command_timeout_s, t.command_repeat_s) == pytest.approx((453.2, 226.6), abs=0.05)
    assert link_timing("lan").command_timeout_s == 30.0 and link_timing("lan").command_repeat_s == 2.0
