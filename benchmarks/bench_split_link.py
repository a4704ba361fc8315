"""Split link over emulated modems vs the relay, same traffic, same seed: labels delivered, goodput, round trip.

    python benchmarks/bench_split_link.py [--loss 0.1] [--seed 7] [--seeds 8] [--drivers transparent,micromodem,iridium]
    python benchmarks/bench_split_link.py --wall 10   # also: the real shells over ptys and Zenoh, 10 round trips

Simulated time, deterministic, a few seconds of wall time. For each preset (whoi-fsk0, whoi-psk5,
iridium-sbd) the vehicle offers a label request with a 300-byte JPEG thumbnail every ``period`` seconds
for ``duration`` seconds, and the topside labels each request the moment it arrives. The same schedule
runs through

* the relay: :class:`link.relay_core.RelayCore` (both endpoints + the channel model in one process);
* the split link: two :class:`link.split_core.SplitCore` with their real modem drivers, two modem
  emulators and the channel model between them (:class:`sim.modems.water.SimulatedSplitLink`) -- what
  ``corobot link --side`` + ``corobot modem-water`` run, minus the ptys and Zenoh (their own cost is
  measured by tests/integration/test_split_link.py: a few milliseconds per hop).

Columns: requests offered / delivered to topside, labels delivered to the vehicle, goodput (payload bits
of delivered requests and labels per second of mission), round trip (request offered -> its label at the
vehicle: median and max, seconds), transmissions (both sides). The goal is the relay's counts.
Drivers that have not landed, or whose modem cannot run a preset (a Micro-Modem on Iridium), are skipped
and said so. Then, over ``--seeds`` loss seeds, the paired difference split - relay in requests and labels
delivered (mean and range): with loss, one different frame reshuffles every later loss draw, so single-seed
differences are partly chance; a mean away from 0 is a real difference in behaviour.

Then **the link's ceiling** (``--ceiling``, on by default): for each preset, the payload rate the modem
itself allows in one direction -- one transmission's bytes (frames x frame size: Micro-Modem FSK rate 0
1 x 32 B, PSK rate 5 8 x 256 B; Iridium SBD 340 B MO) over the time it holds the transmitter (the
per-packet overhead -- cycle-init mini-packet, acquisition and turnaround, or the SBD session set-up --
plus the airtime, plus on a half-duplex medium the propagation delay, as :mod:`link.presets` documents
them) -- beside what the split link carries with the mission's own traffic: the vehicle sends label
requests with 300 B thumbnails one after another (the next as soon as the last reached topside), every
message sealed with the 13-byte envelope, while the vehicle also sends telemetry every 10 s and a heartbeat
every 5 s and topside a heartbeat every second and an Ack of each request (the processes' defaults).
Achieved is the sealed label-request bytes delivered per second (the framing, acks and background are
the protocol's cost); ``unpaced`` is the same with heartbeats and telemetry not paced to the link
(``QueueConfig.link_share`` unset: the behaviour before it existed).

``--breakdown``: where each packet's time goes with that backlog -- every transmission decoded as it
enters the water and its bytes counted as framing (frame header, CRC), record headers, link acks, seal and
payload per message class, beside the idle medium (``--only-ceiling --breakdown``: just these two tables).

``--wall N``: N label request / label round trips at whoi-psk5 through the real processes' code in wall
time -- two ``corobot link --side`` shells (threads) on the ptys of ``corobot modem-water``'s shell, two
Zenoh networks -- against the relay's model fed the same messages at the same moments: the shells' own
delay (delivery seen on Zenoh minus the model's time), in milliseconds.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corobot.link.presets import DEFAULT_QUEUES, preset  # noqa: E402
from corobot.link.relay_core import Delivery, RelayCore  # noqa: E402
from corobot.link.simulator import transmission_hold_s  # noqa: E402
from corobot.shared import auth, codec, topics  # noqa: E402
from corobot.shared.messages import Heartbeat, Label, LabelRequest, MissionState, Telemetry, ack_for  # noqa: E402

M = "bench"
THUMBNAIL_BYTES = 300
# preset -> (request period s, mission duration s, drivers that make sense there)
PLAN = {
    "whoi-fsk0": (120.0, 3600.0, ("transparent", "micromodem")),
    "whoi-psk5": (15.0, 900.0, ("transparent", "micromodem")),
    "iridium-sbd": (60.0, 3600.0, ("transparent", "iridium")),
}


def request(image_id: int) -> bytes:
    return codec.encode(
        LabelRequest(
            mission_id=M,
            image_id=image_id,
            stamp_s=float(image_id),
            north_m=10.0,
            east_m=20.0,
            cell_ix=3,
            cell_iy=4,
            jpeg=b"\xff\xd8" + bytes(THUMBNAIL_BYTES - 2),
            selector="regret",
            utility=0.25,
        )
    )


def label(image_id: int) -> bytes:
    return codec.encode(
        Label(mission_id=M, image_id=image_id, interesting=image_id % 3 == 0, operator="bot", stamp_s=float(image_id))
    )


def image_id_of(payload: bytes) -> int:
    return codec.decode(payload).image_id


def labeller(t: float, d) -> list:
    if d.kind == "label_request":
        return [("topside", topics.topside_out(M, "label"), label(image_id_of(d.payload)))]
    return []


def schedule(period_s: float, duration_s: float) -> list[tuple[float, int]]:
    return [(i * period_s, i) for i in range(int(duration_s // period_s))]


class Tally:
    def __init__(self, offered: dict[int, float]) -> None:
        self.offered = offered
        self.requests: set[int] = set()
        self.labels: dict[int, float] = {}
        self.bits = 0

    def add(self, t: float, kind: str, payload: bytes) -> None:
        self.bits += 8 * len(payload)
        if kind == "label_request":
            self.requests.add(image_id_of(payload))
        elif kind == "label":
            self.labels.setdefault(image_id_of(payload), t)

    def row(self, duration_s: float, transmissions: int) -> dict:
        rtts = [t - self.offered[i] for i, t in self.labels.items()]
        return {
            "offered": len(self.offered),
            "requests": len(self.requests),
            "labels": len(self.labels),
            "goodput_bps": self.bits / duration_s,
            "rtt_median_s": statistics.median(rtts) if rtts else math.nan,
            "rtt_max_s": max(rtts) if rtts else math.nan,
            "transmissions": transmissions,
        }


def run_relay(name: str, loss: float, seed: int) -> dict:
    period, duration, _ = PLAN[name]
    up, down = preset(name, loss_probability=loss)
    core = RelayCore(up, down, mission_id=M, seed=seed, stats_period_s=None)
    pending = schedule(period, duration)
    tally = Tally({i: t for t, i in pending})
    while True:
        t = core.next_deadline()
        t_offer = pending[0][0] if pending else math.inf
        t = min(math.inf if t is None else t, t_offer)
        if t > duration:
            break
        if pending and t_offer <= t:
            core.offer("vehicle", topics.vehicle_out(M, "label_request"), request(pending.pop(0)[1]), t_offer)
        for o in core.advance(t):
            if isinstance(o, Delivery):
                tally.add(o.delivered_at_s, o.kind, o.payload)
                for side, key, payload in labeller(t, o):
                    core.offer(side, key, payload, t)
    stats = core.stats(duration)["directions"]
    return tally.row(duration, stats["up"]["sent"]["transmissions"] + stats["down"]["sent"]["transmissions"])


def run_split(name: str, driver: str, loss: float, seed: int) -> dict:
    from corobot.sim.modems.water import SimulatedSplitLink

    period, duration, _ = PLAN[name]
    up, down = preset(name, loss_probability=loss)
    link = SimulatedSplitLink(driver, up, down, mission_id=M, seed=seed, on_delivery=labeller)
    pending = schedule(period, duration)
    tally = Tally({i: t for t, i in pending})
    for t, i in pending:
        link.run_until(t)
        link.offer("vehicle", topics.vehicle_out(M, "label_request"), request(i), t)
    link.run_until(duration)
    for t, d in link.delivered:
        tally.add(t, d.kind, d.payload)
    sent = sum(link.water.stats[s]["transmissions"] for s in ("vehicle", "topside"))
    return tally.row(duration, sent)


CEILING_PLAN = {  # preset -> (driver, mission seconds)
    "whoi-fsk0": ("micromodem", 3600.0),
    "whoi-psk5": ("micromodem", 900.0),
    "iridium-sbd": ("iridium", 3600.0),
}
KEY = bytes(range(32))


def ceiling_bps(name: str) -> float:
    """The modem's one-direction payload rate at ``name`` (vehicle -> topside): see the module docstring."""
    up, _ = preset(name)
    return up.packet_bytes * 8 / transmission_hold_s(up)


def run_mission_traffic(
    name: str, driver: str, duration_s: float, *, paced: bool = True, backlog: bool = False, tap=None
) -> dict:
    """Label requests over the split link with the processes' background traffic, all sealed: one after the
    other (the next once the last has crossed), or with ``backlog`` the queue topped up every second to enough for a
    full transmission (the link never waits for data: its carrying capacity)."""
    import dataclasses
    import heapq

    from corobot.sim.modems.water import SimulatedSplitLink

    up, down = preset(name)
    queues = dict(DEFAULT_QUEUES) if paced else {k: _unpaced(q) for k, q in DEFAULT_QUEUES.items()}
    depth = up.packet_bytes // THUMBNAIL_BYTES + 2  # enough queued to fill a transmission, few enough not to expire
    if backlog:
        queues["label_request"] = dataclasses.replace(queues["label_request"], order="fifo", max_len=64)
    counters = {"vehicle": 0, "topside": 0}

    def sealed(side: str, msg) -> bytes:
        counters[side] += 1
        sender = auth.Sender.VEHICLE if side == "vehicle" else auth.Sender.TOPSIDE
        return auth.seal(KEY, int(sender), counters[side], codec.encode(msg))

    state = {"next_id": 0, "sent_at": {}, "crossings": [], "bytes": 0}
    link = None

    def offer_request(t: float) -> None:
        i = state["next_id"]
        state["next_id"] += 1
        state["sent_at"][i] = t
        link.offer("vehicle", topics.vehicle_out(M, "label_request"), sealed("vehicle", _request_msg(i)), t)

    def on_delivery(t: float, d) -> list:
        if d.kind != "label_request":
            return []
        msg = codec.decode(auth.peel(d.payload))
        state["crossings"].append(t - state["sent_at"].pop(msg.image_id))
        state["bytes"] += len(d.payload)
        if not backlog:
            pending.append(t)  # the next request, as soon as this one has crossed
        return [("topside", topics.topside_out(M, "ack"), sealed("topside", ack_for(msg, stamp_s=t)))]

    link = SimulatedSplitLink(driver, up, down, mission_id=M, seed=1, on_delivery=on_delivery, queues=queues)
    if tap is not None:
        tap(link)
    pending: list[float] = []
    periodic = [
        (0.0, "vehicle", "telemetry", 10.0),
        (0.0, "vehicle", "heartbeat", 5.0),
        (0.0, "topside", "heartbeat", 1.0),
    ] + ([(1.0, "vehicle", "label_request", 1.0)] if backlog else [])
    heapq.heapify(periodic)
    offer_request(0.0)
    seq = 0
    while periodic[0][0] <= duration_s:
        t, side, kind, period = heapq.heappop(periodic)
        link.run_until(t)
        while pending:
            offer_request(max(pending.pop(0), link.now))
        if kind == "label_request":
            if link.cores["vehicle"].endpoint.queued("label_request") < depth:
                offer_request(t)
            heapq.heappush(periodic, (t + period, side, kind, period))
            continue
        seq += 1
        msg = (
            Telemetry(
                mission_id=M,
                stamp_s=t,
                north_m=1.0,
                east_m=2.0,
                depth_m=3.0,
                heading_rad=0.5,
                mission_step=int(t),
                reward_collected=1,
                reward_estimated=1.5,
                labels_known=2,
                queries_pending=1,
                queue_depth=0,
                state=MissionState.RUNNING,
                autopilot_ok=True,
            )
            if kind == "telemetry"
            else Heartbeat(mission_id=M, node=side, stamp_s=t, seq=seq)
        )
        key = (topics.vehicle_out if side == "vehicle" else topics.topside_out)(M, kind)
        link.offer(side, key, sealed(side, msg), t)
        heapq.heappush(periodic, (t + period, side, kind, period))
    link.run_until(duration_s)
    sent = {s: link.water.stats[s]["transmissions"] for s in ("vehicle", "topside")}
    return {
        "payload_bps": 8 * state["bytes"] / duration_s,
        "requests": len(state["crossings"]),
        "crossing_s": statistics.median(state["crossings"]) if state["crossings"] else math.nan,
        "tx_vehicle": sent["vehicle"],
        "tx_topside": sent["topside"],
    }


def breakdown(name: str, driver: str, duration_s: float) -> tuple[dict[str, float], float, dict]:
    """Where the medium's time goes with a backlog of label requests: ``(budget bytes by category, packets, run)``.

    Every transmission is decoded as it enters the water. A transmission of ``L`` bytes holds the medium
    ``hold(L)`` (overhead, airtime, and on a half-duplex medium the propagation delay); a full packet's hold
    is worth ``packet_bytes`` bytes of the ceiling, so each byte on the wire counts one and a short packet's
    unused time is ``short packet``. Categories: ``framing`` (frame header and trailer: version/node byte,
    CRC-8 where the format has one), ``record headers`` (type, message id, offset, length), ``link acks``,
    ``seal`` (the 13-byte envelope: marker, counter, tag), ``payload`` (the codec bytes), each per message
    class; ``idle`` is time no transmitter held. On a half-duplex medium both sides share one budget (the
    topside's categories are prefixed ``topside``); full duplex counts the vehicle's transmitter only.
    """
    from corobot.link import wire

    up, down = preset(name)
    taps: list[tuple[str, float, list[bytes]]] = []
    classes: dict[str, tuple[str, ...]] = {}

    def tap(link) -> None:
        for side, channel in link.water._tx.items():
            classes[side] = link.cores[side].endpoint.classes
            original = channel.transmit

            def transmit(frames, now, _side=side, _original=original):
                taps.append((_side, now, list(frames)))
                return _original(frames, now)

            channel.transmit = transmit

    run = run_mission_traffic(name, driver, duration_s, backlog=True, tap=tap)
    full_hold = transmission_hold_s(up)
    fixed = full_hold - up.airtime_s(up.packet_bytes)
    per_byte = up.airtime_s(1)
    cats: dict[str, float] = {}

    def add(cat: str, n: float) -> None:
        cats[cat] = cats.get(cat, 0.0) + n

    used = 0.0
    for side, _, frames in taps:
        if not up.half_duplex and side != "vehicle":
            continue
        who = "" if side == "vehicle" else "topside "
        n_bytes = sum(len(f) for f in frames)
        budget = up.packet_bytes * (fixed + per_byte * n_bytes) / full_hold
        used += budget
        add(who + "short packet", budget - n_bytes)
        if driver == "iridium":  # an SBD message: [u16 length][frame] each (link.modems.iridium.pack)
            from corobot.link.modems.iridium import unpack

            frames = [f for message in frames for f in unpack(message)]
            add(who + "driver packing (SBD length prefix)", n_bytes - sum(len(f) for f in frames))
        for frame in frames:
            try:
                _, records = wire.decode_frame(frame)
                version = wire.frame_format(frame)[0]
            except wire.FrameError:
                add(who + "undecodable", len(frame))
                continue
            in_records = 0
            for i, rec in enumerate(records):
                if isinstance(rec, wire.AckRecord):
                    size = wire.ack_record_size(len(rec.wire_ids))
                    add(who + "link acks", size)
                    in_records += size
                    continue
                size = wire.record_size(rec, version=version, to_end=i == len(records) - 1)
                in_records += size
                cls = classes[side][rec.class_index]
                add(f"{who}record headers ({cls})", size - len(rec.data))
                start = (rec.offset or 0) if not rec.indexed else (0 if rec.offset == 0 else up.packet_bytes)
                envelope = 17 if start == 0 and rec.data[:1] and rec.data[0] & 0x10 else 13
                seal = max(0, min(len(rec.data), envelope - start))
                add(f"{who}seal ({cls})", seal)
                add(f"{who}payload ({cls})", len(rec.data) - seal)
            add(who + "framing", len(frame) - in_records)
    add("idle", duration_s / full_hold * up.packet_bytes - used)
    return cats, duration_s / full_hold, run


def show_breakdown() -> None:
    print(
        "\nwhere each packet's bytes go with a backlog of label requests (vehicle -> topside ceiling's budget, "
        "bytes per full packet; half duplex: both sides)"
    )
    for name, (driver, duration) in CEILING_PLAN.items():
        cats, packets, run = breakdown(name, driver, duration)
        up, _ = preset(name)
        print(f"{name} ({driver}, {up.packet_bytes} B per packet, {packets:.0f} packet times in {duration:.0f} s):")
        for cat, n in sorted(cats.items(), key=lambda kv: -kv[1]):
            if abs(n) >= 0.005 * packets:
                print(f"  {cat:38s} {n / packets:7.2f} B  {100 * n / (packets * up.packet_bytes):5.1f} %")


def _unpaced(q):
    import dataclasses

    return dataclasses.replace(q, link_share=None)


def _request_msg(image_id: int) -> LabelRequest:
    return codec.decode(request(image_id))


def show_ceiling() -> None:
    print(
        "\nthe link's ceiling: the modem's own payload rate, vehicle -> topside, beside the sealed label-request "
        "bytes the split link carries with the processes' background traffic"
    )
    print(
        f"{'preset':12s} {'driver':11s} {'ceiling bps':>11s} | {'backlog bps':>11s} {'ratio':>5s} "
        f"{'unpaced':>7s} {'ratio':>5s} | {'one at a time: crossing s':>25s} {'unpaced':>7s} {'tx v/t':>9s}"
    )
    for name, (driver, duration) in CEILING_PLAN.items():
        ceiling = ceiling_bps(name)
        full = run_mission_traffic(name, driver, duration, backlog=True)
        full_unpaced = run_mission_traffic(name, driver, duration, backlog=True, paced=False)
        one = run_mission_traffic(name, driver, duration)
        one_unpaced = run_mission_traffic(name, driver, duration, paced=False)
        print(
            f"{name:12s} {driver:11s} {ceiling:11.2f} | {full['payload_bps']:11.2f} "
            f"{full['payload_bps'] / ceiling:5.2f} {full_unpaced['payload_bps']:7.2f} "
            f"{full_unpaced['payload_bps'] / ceiling:5.2f} | {one['crossing_s']:25.1f} "
            f"{one_unpaced['crossing_s']:7.1f} {one['tx_vehicle']:4d}/{one['tx_topside']:<4d}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--loss", type=float, default=0.1, help="frame loss probability, both directions")
    parser.add_argument("--seed", type=int, default=7, help="loss seed, the same for relay and split link")
    parser.add_argument("--seeds", type=int, default=8, help="seeds 0..N-1 for the paired differences (0: skip)")
    parser.add_argument(
        "--drivers",
        default="transparent,micromodem,iridium",
        help="comma-separated drivers to try (each only where its modem fits the preset)",
    )
    parser.add_argument(
        "--no-ceiling",
        action="store_true",
        help="skip the link's ceiling table (the modem's payload rate against the split link's)",
    )
    parser.add_argument(
        "--breakdown",
        action="store_true",
        help="also print where each packet's bytes go (framing, acks, seal, background, payload) per preset",
    )
    parser.add_argument(
        "--only-ceiling",
        action="store_true",
        help="print only the ceiling table (and --breakdown): skip the relay comparison",
    )
    parser.add_argument(
        "--wall",
        type=int,
        default=0,
        metavar="N",
        help="also N round trips over real ptys and Zenoh, in wall time (default 0: skip)",
    )
    args = parser.parse_args(argv)
    if args.only_ceiling:
        show_ceiling()
        if args.breakdown:
            show_breakdown()
        return 0
    wanted = args.drivers.split(",")
    print(f"same traffic and seed {args.seed}, frame loss {args.loss:g}; 300 B thumbnails, labels at once")
    print(
        f"{'preset':12s} {'link':22s} {'offered':>7s} {'requests':>8s} {'labels':>6s} {'goodput bps':>11s} "
        f"{'rtt med s':>9s} {'rtt max s':>9s} {'tx':>5s}"
    )

    def show(name: str, what: str, r: dict) -> None:
        print(
            f"{name:12s} {what:22s} {r['offered']:7d} {r['requests']:8d} {r['labels']:6d} {r['goodput_bps']:11.2f} "
            f"{r['rtt_median_s']:9.1f} {r['rtt_max_s']:9.1f} {r['transmissions']:5d}"
        )

    for name, (period, duration, drivers) in PLAN.items():
        relay = run_relay(name, args.loss, args.seed)
        show(name, "relay", relay)
        for driver in drivers:
            if driver not in wanted:
                continue
            try:
                split = run_split(name, driver, args.loss, args.seed)
            except (ImportError, Exception) as exc:  # noqa: BLE001 - a driver that has not landed or cannot run here
                print(f"{name:12s} split/{driver:16s} skipped: {type(exc).__name__}: {str(exc)[:80]}")
                continue
            same = all(split[k] == relay[k] for k in ("requests", "labels"))
            show(name, f"split/{driver}", split)
            if not same:
                print(
                    f"{'':35s} counts differ from the relay: requests {split['requests'] - relay['requests']:+d}, "
                    f"labels {split['labels'] - relay['labels']:+d}"
                )
    if args.seeds:
        print(f"\nsplit - relay over seeds 0..{args.seeds - 1}, frame loss {args.loss:g}: mean [min, max]")
        for name, (_, _, drivers) in PLAN.items():
            relays = [run_relay(name, args.loss, seed) for seed in range(args.seeds)]
            for driver in (d for d in drivers if d in wanted):
                try:
                    splits = [run_split(name, driver, args.loss, seed) for seed in range(args.seeds)]
                except Exception:  # noqa: BLE001 - said in the table above
                    continue
                cells = []
                for k in ("requests", "labels"):
                    diff = [sp[k] - r[k] for sp, r in zip(splits, relays)]
                    cells.append(
                        f"{k} {statistics.mean(diff):+.2f} [{min(diff):+d}, {max(diff):+d}] "
                        f"of {statistics.mean(r[k] for r in relays):.1f}"
                    )
                print(f"{name:12s} split/{driver:16s} " + "; ".join(cells))
    if not args.no_ceiling:
        show_ceiling()
    if args.breakdown:
        show_breakdown()
    if args.wall:
        wall_round_trips(args.wall)
    return 0


def wall_round_trips(n: int, name: str = "whoi-psk5") -> None:
    """``n`` request/label round trips through the shells over ptys and Zenoh; delay beyond the model, ms."""
    import socket
    import tempfile
    import threading
    import time

    import zenoh

    from corobot.link.presets import DEFAULT_QUEUES
    from corobot.link.relay_config import load_config
    from corobot.link.simulator import LinkSimulator
    from corobot.link.split import main as split_main
    from corobot.link.split_config import SplitConfig
    from corobot.shared.clock import MonotonicClock
    from corobot.shared.zenoh_config import session_json5
    from corobot.sim.modems.water import WaterShell, build_water

    def free_port() -> int:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            return sock.getsockname()[1]

    up, down = preset(name)
    water = WaterShell(build_water("transparent", up, down))
    stop = threading.Event()
    threads = [threading.Thread(target=water.run, args=(stop,), kwargs={"poll_s": 0.02}, daemon=True)]
    clock = MonotonicClock()
    ports = {"vehicle": free_port(), "topside": free_port()}
    tmp = tempfile.mkdtemp(prefix="bench-split-")
    for side in ports:
        link = load_config(
            preset_name=name,
            mission_id=M,
            networks=(),
            data_dir=f"{tmp}/{side}",
            **{f"{side}_listen": [f"tcp/127.0.0.1:{ports[side]}"]},
        )
        config = SplitConfig(link=link, side=side, modem=f"serial:{water.paths[side]}", driver="transparent")
        threads.append(threading.Thread(target=split_main, args=(config, clock, stop), daemon=True))
    for t in threads:
        t.start()
    heard: dict[bytes, float] = {}
    cond = threading.Condition()

    def on(sample) -> None:
        with cond:
            heard.setdefault(sample.payload.to_bytes(), clock.now())
            cond.notify_all()

    sessions = {
        side: zenoh.open(zenoh.Config.from_json5(session_json5((), [f"tcp/127.0.0.1:{port}"])))
        for side, port in ports.items()
    }
    subs = [
        sessions["vehicle"].declare_subscriber(topics.vehicle_in(M, "label"), on),
        sessions["topside"].declare_subscriber(topics.topside_in(M, "label_request"), on),
    ]
    time.sleep(2.0)  # both halves up and connected

    def wait(payload: bytes) -> float:
        deadline = time.monotonic() + 60
        with cond:
            while payload not in heard:
                if not cond.wait(max(0.0, deadline - time.monotonic())):
                    raise SystemExit(f"a message did not cross within 60 s (wall round trip {len(heard)})")
            return heard[payload]

    sim = LinkSimulator(up, down, DEFAULT_QUEUES, max_payload_bytes=codec.DEFAULT_MAX_BYTES)
    model: dict[bytes, float] = {}
    t0 = clock.now()
    extra_ms = []
    try:
        for i in range(n):
            for side, kind, payload in (("vehicle", "label_request", request(i)), ("topside", "label", label(i))):
                t_pub = clock.now()
                key = (topics.vehicle_out if side == "vehicle" else topics.topside_out)(M, kind)
                sessions[side].put(key, payload)
                sim.push(side, kind, payload, now=max(t_pub - t0, sim.now))
                t_in = wait(payload)
                while payload not in model:
                    for t_arrive, _, msg in sim.run_until(sim.next_deadline()):
                        model[msg.payload] = t_arrive
                extra_ms.append(1000 * ((t_in - t0) - model[payload]))
    finally:
        for sub in subs:
            sub.undeclare()
        for session in sessions.values():
            session.close()
        stop.set()
        for t in threads:
            t.join(10)
        water.close()
    print(
        f"\nwall time, {name}, {n} round trips over ptys + Zenoh (transparent driver): delivery minus the "
        f"relay model's time, ms: median {statistics.median(extra_ms):.1f}, max {max(extra_ms):.1f}, "
        f"min {min(extra_ms):.1f}"
    )


if __name__ == "__main__":
    sys.exit(main())
