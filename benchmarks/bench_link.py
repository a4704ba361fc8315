"""Link layer benchmarks: goodput under saturation, timing error, protocol overhead.

    python benchmarks/bench_link.py

All in simulated time (deterministic, a few seconds of wall time):

1. Goodput: the vehicle has an unbounded backlog of 300-byte messages; delivered
   payload bits per second divided by the configured bitrate. The "ceiling"
   column is what the channel model allows before our protocol spends a byte:
   airtime of a full packet over the time one transmission takes (overhead +
   airtime, plus propagation on half-duplex media, where each turn waits for
   its last bit to arrive). "framing" is payload bytes / frame bytes sent.
2. Timing error: simulated delivery time minus the closed form
   ``t0 + overhead + bytes*8/bitrate + latency`` (per transmission) for a 10-byte
   label and a 300-byte thumbnail on an idle link. Should be float noise.
3. Protocol overhead: wire bytes minus payload bytes for one message, and the
   extra airtime that costs at the preset's bitrate.
4. Real-time relay (``corobot link`` in-process, two real Zenoh peer networks on
   loopback, time scale 20): delivery time seen by a fake vehicle/topside minus
   the sans-IO model's time for the same pushes at the same moments, in wall
   milliseconds, over label request / label round trips; and the relay loop's
   own lag (publish time minus model time). Skip with ``--no-realtime``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.link.endpoint import Endpoint  # noqa: E402
from corobot.link.presets import DEFAULT_QUEUES, PRESETS, preset  # noqa: E402
from corobot.link.queues import QueueConfig  # noqa: E402
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator  # noqa: E402

THUMBNAIL_BYTES = 300
LABEL_BYTES = 10


def goodput(name: str, transmissions: int = 60) -> tuple[float, float, float]:
    up, down = preset(name)
    per_tx = up.packet_bytes
    n_msgs = max(4, transmissions * per_tx // THUMBNAIL_BYTES)
    queues = {"bulk": QueueConfig(max_len=n_msgs + 1)}
    sim = LinkSimulator(up, down, queues, seed=0)
    payload = bytes(THUMBNAIL_BYTES)
    for _ in range(n_msgs):
        sim.push(VEHICLE, "bulk", payload, now=0.0)
    last = 0.0
    delivered = 0
    while (t := sim.next_deadline()) is not None:
        for t_arrive, _, msg in sim.run_until(t):
            last = t_arrive
            delivered += len(msg.payload)
    assert delivered == n_msgs * THUMBNAIL_BYTES, (name, delivered)
    ratio = delivered * 8 / last / up.bitrate_bps
    airtime = up.airtime_s(up.packet_bytes)
    turn = up.overhead_s_per_transmission + airtime + (up.one_way_latency_s if up.half_duplex else 0.0)
    ceiling = airtime / turn
    stats = sim.stats()[VEHICLE]
    framing = stats["payload_bytes_sent"] / stats["bytes_sent"]
    return ratio, ceiling, framing


def timing_error(name: str, size: int, side: str) -> float:
    """Max |simulated - closed form| delivery time of one message over three start times."""
    up, down = preset(name)
    cfg = up if side == VEHICLE else down
    worst = 0.0
    for t0 in (0.0, 1234.5678, 98765.4321):
        sim = LinkSimulator(up, down, {"m": QueueConfig()}, seed=0, start_s=t0)
        # the frames it will send, from an identical endpoint, to know the bytes per transmission
        probe = Endpoint(
            {"m": QueueConfig()},
            frame_bytes=cfg.frame_bytes,
            frames_per_transmission=cfg.frames_per_transmission,
            node_id=1,
        )
        probe.push("m", bytes(size), t0)
        transmissions = []
        while frames := probe.next_transmission(t0):
            transmissions.append(sum(len(f) for f in frames))
        period = cfg.overhead_s_per_transmission + cfg.airtime_s(cfg.packet_bytes)
        if cfg.half_duplex:
            period += cfg.one_way_latency_s
        expected = (
            t0
            + (len(transmissions) - 1) * period
            + cfg.overhead_s_per_transmission
            + cfg.airtime_s(transmissions[-1])
            + cfg.one_way_latency_s
        )
        sim.push(side, "m", bytes(size), now=t0)
        got = []
        while (t := sim.next_deadline()) is not None:
            got += sim.run_until(t)
        [(t_arrive, _, _)] = got
        worst = max(worst, abs(t_arrive - expected))
    return worst


def _frames_for(cfg, queues, msg_class: str, size: int) -> tuple[Endpoint, list[bytes]]:
    ep = Endpoint(
        queues,
        frame_bytes=cfg.frame_bytes,
        frames_per_transmission=cfg.frames_per_transmission,
        node_id=1,
        default_retry_timeout_s=60.0,
    )
    ep.push(msg_class, bytes(size), 0.0)
    frames: list[bytes] = []
    while out := ep.next_transmission(0.0):
        frames += out
    return ep, frames


def overhead(name: str) -> dict[str, float]:
    """Wire bytes beyond the payload: thumbnail up (unreliable), label down plus its ack back up."""
    up, down = preset(name)
    _, thumb = _frames_for(up, DEFAULT_QUEUES, "label_request", THUMBNAIL_BYTES)
    _, label = _frames_for(down, DEFAULT_QUEUES, "label", LABEL_BYTES)
    vehicle = Endpoint(
        DEFAULT_QUEUES,
        frame_bytes=up.frame_bytes,
        frames_per_transmission=up.frames_per_transmission,
        node_id=2,
        default_retry_timeout_s=60.0,
    )
    for frame in label:
        vehicle.receive(frame, 1.0)
    acks = vehicle.next_transmission(1.0)  # the ack alone (nothing to piggyback it on)
    thumb_over = sum(map(len, thumb)) - THUMBNAIL_BYTES
    label_over = sum(map(len, label)) - LABEL_BYTES
    ack_bytes = sum(map(len, acks))
    return {
        "thumb_frames": len(thumb),
        "thumb_over": thumb_over,
        "label_over": label_over,
        "ack_bytes": ack_bytes,
        "thumb_over_s": up.airtime_s(thumb_over),
        "label_over_s": down.airtime_s(label_over) + up.airtime_s(ack_bytes),
    }


def realtime_relay(name: str = "nanomodem", rounds: int = 20, scale: float = 20.0) -> dict[str, float]:
    """End-to-end delivery error of the real relay vs the model, wall seconds (see the module docstring)."""
    import socket
    import threading

    import zenoh

    from corobot.link.relay import main as relay_main
    from corobot.link.relay_config import load_config
    from corobot.shared import codec, topics
    from corobot.shared.clock import ScaledClock
    from corobot.shared.messages import Label, LabelRequest
    from corobot.shared.zenoh_config import session_json5

    def port() -> int:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            return sock.getsockname()[1]

    m, clock, ports = "bench", ScaledClock(scale), (port(), port())
    config = load_config(
        preset_name=name,
        mission_id=m,
        time_scale=scale,
        stats_period_s=1.0,
        vehicle_listen=[f"tcp/127.0.0.1:{ports[0]}"],
        topside_listen=[f"tcp/127.0.0.1:{ports[1]}"],
    )
    stop, holder = threading.Event(), []
    thread = threading.Thread(target=relay_main, args=(config, clock, stop, holder), daemon=True)
    thread.start()
    heard: dict[bytes, float] = {}
    cond = threading.Condition()

    def on(sample) -> None:
        t = clock.now()
        with cond:
            heard.setdefault(sample.payload.to_bytes(), t)
            cond.notify_all()

    def wait(payload: bytes) -> float:
        with cond:
            assert cond.wait_for(lambda: payload in heard, 30.0), "relay did not deliver"
            return heard[payload]

    peers = []
    for p, keys in zip(
        ports, ([topics.vehicle_in_all(m), topics.link_stats(m)], [topics.topside_in_all(m), topics.link_stats(m)])
    ):
        session = zenoh.open(zenoh.Config.from_json5(session_json5((), [f"tcp/127.0.0.1:{p}"])))
        peers.append((session, [session.declare_subscriber(k, on) for k in keys]))
    with cond:  # connected once both peers hear stats
        assert cond.wait_for(lambda: sum(1 for k in heard if k.startswith(b"{")) >= 2, 30.0)
    up, down = preset(name)
    shadow = LinkSimulator(up, down, DEFAULT_QUEUES, max_payload_bytes=codec.DEFAULT_MAX_BYTES)
    model: dict[bytes, float] = {}

    def model_time(payload: bytes) -> float:
        while payload not in model:
            for t_arrive, _, msg in shadow.run_until(shadow.next_deadline()):
                model[msg.payload] = t_arrive
        return model[payload]

    errors = []
    for i in range(rounds):
        for side, key, msg in (
            (
                VEHICLE,
                topics.vehicle_out(m, "label_request"),
                LabelRequest(
                    mission_id=m,
                    image_id=i,
                    stamp_s=0.0,
                    north_m=0,
                    east_m=0,
                    cell_ix=0,
                    cell_iy=0,
                    jpeg=b"\xff\xd8" + bytes(20),
                    selector="regret",
                ),
            ),
            (
                TOPSIDE,
                topics.topside_out(m, "label"),
                Label(mission_id=m, image_id=i, interesting=bool(i % 2), operator="bench", stamp_s=0.0),
            ),
        ):
            data = codec.encode(msg)
            session = peers[0 if side == VEHICLE else 1][0]
            t_pub = clock.now()
            session.put(key, data)
            shadow.push(side, topics.kind_of(msg).value, data, now=max(t_pub, shadow.now))
            errors.append((wait(data) - model_time(data)) / scale)
    stop.set()
    thread.join(10.0)
    for session, subs in peers:
        for sub in subs:
            sub.undeclare()
        session.close()
    final = holder[0].final_stats
    lags = [final["directions"][d]["delivery_lag_s"] for d in ("up", "down")]
    errors.sort()
    return {
        "n": len(errors),
        "p50": errors[len(errors) // 2],
        "p95": errors[int(0.95 * (len(errors) - 1))],
        "max": errors[-1],
        "min": errors[0],
        "lag_mean": sum(lag["mean"] * lag["n"] for lag in lags) / sum(lag["n"] for lag in lags) / scale,
        "lag_max": max(lag["max"] for lag in lags) / scale,
    }


def main() -> None:
    start = time.perf_counter()
    print("1. Goodput under saturation (300-byte messages, vehicle -> topside)")
    print(
        f"   {'preset':<12} {'bitrate':>10} {'goodput/bitrate':>16} {'ceiling':>8} {'framing':>8} {'protocol eff.':>13}"
    )
    for name in PRESETS:
        up, _ = preset(name)
        ratio, ceiling, framing = goodput(name)
        print(
            f"   {name:<12} {up.bitrate_bps:>10.0f} {ratio:>16.3f} {ceiling:>8.3f} {framing:>8.3f} "
            f"{ratio / ceiling:>13.3f}"
        )
    print("   (protocol eff. = goodput/ceiling: what framing, headers and partly filled packets cost)")

    print("\n2. Timing error: simulated - analytic delivery time, idle link, worst of 3 start times")
    print(f"   {'preset':<12} {'label up':>10} {'label down':>11} {'thumb up':>10} {'thumb down':>11}")
    for name in PRESETS:
        errs = [
            timing_error(name, LABEL_BYTES, VEHICLE),
            timing_error(name, LABEL_BYTES, TOPSIDE),
            timing_error(name, THUMBNAIL_BYTES, VEHICLE),
            timing_error(name, THUMBNAIL_BYTES, TOPSIDE),
        ]
        print(f"   {name:<12} " + " ".join(f"{e:>10.1e}" for e in errs))

    print(
        f"\n3. Protocol overhead for one {THUMBNAIL_BYTES}-byte thumbnail (up, unreliable) and one "
        f"{LABEL_BYTES}-byte label (down, reliable, acked)"
    )
    print(
        f"   {'preset':<12} {'thumb frames':>12} {'thumb bytes':>12} {'(airtime s)':>11} "
        f"{'label bytes':>12} {'+ack bytes':>10} {'(airtime s)':>11}"
    )
    for name in PRESETS:
        o = overhead(name)
        print(
            f"   {name:<12} {o['thumb_frames']:>12d} {o['thumb_over']:>12d} {o['thumb_over_s']:>11.3g} "
            f"{o['label_over']:>12d} {o['ack_bytes']:>10d} {o['label_over_s']:>11.3g}"
        )

    if "--no-realtime" not in sys.argv:
        print("\n4. Real-time relay over Zenoh on loopback (nanomodem, time scale 20): delivery time - model, wall ms")
        r = realtime_relay()
        print(
            f"   {r['n']} messages: min {1e3 * r['min']:.2f}, median {1e3 * r['p50']:.2f}, "
            f"p95 {1e3 * r['p95']:.2f}, max {1e3 * r['max']:.2f}"
        )
        print(
            f"   of which the relay loop (publish - model time): mean {1e3 * r['lag_mean']:.3f}, "
            f"max {1e3 * r['lag_max']:.3f}; the rest is two Zenoh hops and callback threads"
        )
    print(f"\n   done in {time.perf_counter() - start:.2f} s wall time")


if __name__ == "__main__":
    main()
