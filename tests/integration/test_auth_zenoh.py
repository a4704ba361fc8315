"""Authentication over real Zenoh on loopback: an attacker session on the networks, the real receive paths.

The vehicle's :class:`~vehicle.zenoh_io.ZenohTransport` (what the node reads),
the topside station, and the link relay between them (which has no key and
must carry sealed bytes unchanged). The attacker knows every key expression
and the codec, not the mission key.
"""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from corobot.shared import auth, codec, topics  # noqa: E402
from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.shared.keyfile import write_key_file  # noqa: E402
from corobot.shared.messages import (  # noqa: E402
    CommandKind,
    Heartbeat,
    Label,
    LabelRequest,
    OperatorCommand,
    Telemetry,
)
from corobot.shared.secure_port import Edge  # noqa: E402
from corobot.shared.zenoh_config import session_json5  # noqa: E402
from corobot.vehicle.zenoh_io import ZenohTransport  # noqa: E402
from tests.world_files import write_world_file  # noqa: E402

M = "authtest"
KEY = bytes(range(32))
WRONG = bytes(range(100, 132))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout_s=15.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def session(listen=(), connect=()):
    return zenoh.open(zenoh.Config.from_json5(session_json5(listen, connect)))


def label(image_id, interesting=True):
    return Label(mission_id=M, image_id=image_id, interesting=interesting, operator="oracle", stamp_s=1.0)


def abort(command_id=77):
    return OperatorCommand(mission_id=M, command_id=command_id, stamp_s=1.0, command=CommandKind.ABORT)


class GenuineStation:
    """The station's side of the secure edge (memory only), bound to a vehicle's nonce: what it seals verifies."""

    def __init__(self, vehicle_nonce):
        self.edge = Edge(KEY, "station")
        self.edge.state.nonce = vehicle_nonce  # as if it had heard the vehicle's hello

    @property
    def bound(self):
        return auth.binding(self.edge.run, self.edge.nonce)

    def seal(self, payload):
        return self.edge.seal("", payload)


class Vehicle:
    """The vehicle side: its own session listening, a ZenohTransport on it; ``got`` collects what it delivers."""

    def __init__(self, key=KEY, replay_file=None, endpoint=None):
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.session = session(listen=[self.endpoint])
        self.transport = ZenohTransport(self.session, M, key=key, replay_file=replay_file)
        self.got = []

    def drain(self, cls=(Label, OperatorCommand)):
        """Everything delivered so far of type ``cls`` (the attacker fixture's connection heartbeats left out)."""
        self.got += self.transport.receive()
        return [m for m in self.got if isinstance(m, cls)]

    def close(self):
        self.transport.close()
        self.session.close()


@pytest.fixture
def vehicle():
    v = Vehicle()
    yield v
    v.close()


@pytest.fixture
def attacker(vehicle):
    """A session on the vehicle's network, plus a genuine topside sealer, connected once a heartbeat gets through."""
    s = session(connect=[vehicle.endpoint])
    genuine = GenuineStation(vehicle.transport.edge.nonce)
    hb_key = topics.vehicle_in(M, topics.HEARTBEAT)

    def connected():
        s.put(hb_key, genuine.seal(codec.encode(Heartbeat(mission_id=M, node="topside", stamp_s=0.0, seq=0))))
        return vehicle.drain(Heartbeat)

    wait_for(connected, what="the vehicle to hear a genuine heartbeat")  # a hello: the vehicle takes the run
    genuine.edge.confirmed = True  # as if the vehicle's compact reply had come back: 13-byte envelopes now
    vehicle.got.clear()
    yield s, genuine
    s.close()


def test_forged_unkeyed_and_replayed_are_refused_genuine_applied(vehicle, attacker):
    s, genuine = attacker
    lkey, ckey = topics.vehicle_in(M, topics.LABEL), topics.vehicle_in(M, topics.COMMAND)
    now = auth.counter_at(time.time())
    attacks = [
        (lkey, auth.seal(WRONG, auth.Sender.TOPSIDE, now, codec.encode(label(1, False)))),  # wrong key
        (ckey, auth.seal(WRONG, auth.Sender.COMMAND, now, codec.encode(abort()))),  # forged abort
        (lkey, codec.encode(label(2, False))),  # unkeyed label
        (ckey, codec.encode(abort(78))),  # unkeyed abort
        (ckey, genuine.seal(codec.encode(abort(79)))[:-1] + b"\x00"),  # altered payload
        (
            ckey,
            auth.seal(KEY, auth.Sender.VEHICLE, now, codec.encode(abort(80)), bound=genuine.bound),
        ),  # vehicle's own, reflected
    ]
    for key, payload in attacks:
        s.put(key, payload)
    good = genuine.seal(codec.encode(label(3, True)))
    s.put(lkey, good)
    wait_for(lambda: vehicle.drain(), what="the genuine label")
    s.put(lkey, good)  # the genuine bytes again: a replay
    # verified on the node's thread (receive), as the node drains its inbox
    wait_for(
        lambda: (vehicle.drain(), vehicle.transport.refusals.total >= len(attacks) + 1)[1], what="every attack counted"
    )
    time.sleep(0.3)  # anything else would have arrived by now
    assert vehicle.drain() == [label(3, True)]  # the node sees only the genuine label, once
    assert vehicle.transport.refused == {
        "forged": 3,
        "replayed": 2,
        "unkeyed": 2,
        "malformed": 0,
        "other-run": 0,
        "future": 0,
    }
    # the genuine abort is obeyed (reaches the node)
    s.put(ckey, genuine.seal(codec.encode(abort(81))))
    wait_for(lambda: vehicle.drain(OperatorCommand), what="the genuine abort")
    assert vehicle.drain() == [label(3, True), abort(81)]


def test_genuine_messages_recorded_before_a_vehicle_restart_stay_refused(tmp_path):
    """The replay memory is in the vehicle's data folder: a restart forgets no replay."""
    replay_file = tmp_path / "replay.json"
    first = Vehicle(replay_file=replay_file)
    genuine = GenuineStation(first.transport.edge.nonce)
    lkey = topics.vehicle_in(M, topics.LABEL)
    recorded = [genuine.seal(codec.encode(label(i))) for i in range(3)]  # hellos: the first gives the run
    s = session(connect=[first.endpoint])
    try:
        wait_for(lambda: (s.put(lkey, recorded[0]), first.drain())[1], what="the first genuine label")
        for data in recorded[1:]:
            s.put(lkey, data)
        wait_for(lambda: len(first.drain()) == 3, what="three genuine labels")
    finally:
        s.close()
        first.close()
    again = Vehicle(replay_file=replay_file, endpoint=first.endpoint)  # restarted, same data folder
    s = session(connect=[again.endpoint])
    try:
        fresh = genuine.seal(codec.encode(label(9)))

        def fresh_arrives():
            for data in recorded:
                s.put(lkey, data)  # the attacker replays what it recorded before the restart
            s.put(lkey, fresh)
            return [m for m in again.drain() if m.image_id == 9]

        wait_for(fresh_arrives, what="a fresh label after the restart")
        assert [m.image_id for m in again.drain()] == [9]  # not one replay among them
        assert again.transport.refused.get("replayed", 0) >= len(recorded)
    finally:
        s.close()
        again.close()


def test_reordered_genuine_messages_accepted_once_each(vehicle, attacker):
    s, genuine = attacker
    lkey = topics.vehicle_in(M, topics.LABEL)
    sealed = [genuine.seal(codec.encode(label(10 + i))) for i in range(5)]
    for i in (4, 0, 3, 1, 2):  # the link's priority queues reordered them
        s.put(lkey, sealed[i])
    wait_for(lambda: len(vehicle.drain()) >= 5, what="five labels")
    for b in sealed:
        s.put(lkey, b)
    wait_for(lambda: (vehicle.drain(), vehicle.transport.refused["replayed"] >= 5)[1], what="five replays refused")
    assert sorted(m.image_id for m in vehicle.drain()) == [10, 11, 12, 13, 14]


@pytest.mark.parametrize(
    "blob",
    [
        {"directions": {"up": {"queued": -1}}},
        {"directions": {"up": {"queued": 18446744073709551616}}},
        {"directions": {"up": {"queued": 2**31}}},
        {"directions": {"up": {"queued": 2**31 - 1}}},  # issue 17's forged value, reported in sealed telemetry
        {"directions": {"up": {"queued": 0xFFFF // 2 + 1}}},  # more than any relay's queues can hold
        {"directions": {"up": {"queued": 1.5}}},
        {"directions": {"up": {"queued": "3"}}},
        {"directions": {"up": {"queued": True}}},
        {"directions": {"up": {"queued": [1]}}},
        {"directions": {"up": []}},
        {"directions": "up"},
        [1, 2, 3],
        "not json {",
        None,
    ],
)
def test_link_stats_garbage_keeps_the_transport_usable(vehicle, attacker, blob):
    s, genuine = attacker
    stats_key = topics.link_stats(M)
    s.put(stats_key, json.dumps({"directions": {"up": {"queued": 7}}}).encode())
    wait_for(lambda: vehicle.transport.link_queue_depth == 7, what="a good depth")
    before = vehicle.transport.malformed
    payload = blob.encode() if isinstance(blob, str) else b"\xff\xfe" if blob is None else json.dumps(blob).encode()
    s.put(stats_key, payload)
    wait_for(lambda: vehicle.transport.malformed > before, what="the garbage counted as malformed")
    depth = vehicle.transport.link_queue_depth
    assert depth == 7 and type(depth) is int
    # what the node builds from it is still valid, and the transport still delivers
    Telemetry(
        mission_id=M,
        stamp_s=0.0,
        north_m=0,
        east_m=0,
        depth_m=0,
        heading_rad=0,
        mission_step=0,
        reward_collected=0,
        reward_estimated=0,
        labels_known=0,
        queries_pending=0,
        queue_depth=depth,
        state="running",
        autopilot_ok=True,
    )
    s.put(topics.vehicle_in(M, topics.LABEL), genuine.seal(codec.encode(label(5))))
    wait_for(lambda: vehicle.drain(), what="a label after the garbage")


def test_insecure_transport_takes_plain_and_sealed():
    v = Vehicle(key=None)
    s = session(connect=[v.endpoint])
    try:

        def connected():
            s.put(topics.vehicle_in(M, topics.LABEL), codec.encode(label(1)))
            return v.drain()

        wait_for(connected, what="a plain label")
        s.put(topics.vehicle_in(M, topics.LABEL), auth.seal(WRONG, 2, 1, codec.encode(label(2))))
        wait_for(lambda: any(m.image_id == 2 for m in v.drain()), what="a sealed label, unverified")
        assert v.transport.refusals.total == 0
    finally:
        s.close()
        v.close()


def test_through_the_relay_the_tag_passes_unchanged_and_forgeries_stop_at_the_vehicle(tmp_path, vehicle):
    from corobot.link.relay import main as relay_main
    from corobot.link.relay_config import load_config

    tport = free_port()
    config = load_config(
        preset_name="lan",
        mission_id=M,
        time_scale=10.0,
        stats_period_s=0.5,
        vehicle_connect=[vehicle.endpoint],
        topside_listen=[f"tcp/127.0.0.1:{tport}"],
    )
    stop, holder = threading.Event(), []
    thread = threading.Thread(target=relay_main, args=(config, ScaledClock(10.0), stop, holder), daemon=True)
    thread.start()
    raw: list[bytes] = []
    sniffer = vehicle.session.declare_subscriber(
        topics.vehicle_in(M, topics.LABEL), lambda sample: raw.append(sample.payload.to_bytes())
    )
    topside = session(connect=[f"tcp/127.0.0.1:{tport}"])  # the attacker on the topside network
    genuine = GenuineStation(vehicle.transport.edge.nonce)
    try:
        out_key = topics.topside_out(M, topics.LABEL)

        def connected():
            topside.put(out_key, genuine.seal(codec.encode(label(100))))
            return vehicle.drain()

        wait_for(connected, 30, "a genuine label through the relay")
        good = genuine.seal(codec.encode(label(101)))
        topside.put(out_key, good)
        wait_for(lambda: good in raw, what="the genuine bytes delivered")  # unchanged: the same 13 + n bytes
        forged = auth.seal(WRONG, auth.Sender.TOPSIDE, auth.counter_at(time.time()), codec.encode(label(102, False)))
        topside.put(out_key, forged)
        topside.put(out_key, good)  # replayed through the link
        wait_for(
            lambda: (
                vehicle.drain(),
                vehicle.transport.refused["forged"] >= 1 and vehicle.transport.refused["replayed"] >= 1,
            )[1],
            what="forged and replayed refused at the vehicle",
        )
        assert {m.image_id for m in vehicle.drain()} == {100, 101}  # the forged 102 never reached the node
    finally:
        stop.set()
        thread.join(10)
        sniffer.undeclare()
        topside.close()
    down = holder[0].final_stats["directions"]["down"]
    assert down["delivered"]["bytes"] >= 3 * len(good)  # the envelopes crossed the shaped link, counted


def test_topside_station_refuses_forged_and_replayed_label_requests(tmp_path):
    from corobot.topside.config import StationConfig
    from corobot.topside.station import TopsideStation

    world = tmp_path / "world.npz"
    write_world_file(world, np.array([[True, False], [False, True]]))
    key_file = tmp_path / "mission.key"
    write_key_file(key_file, KEY)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = StationConfig(
        mission=M,
        data_dir=str(tmp_path / "data"),
        listen=(endpoint,),
        world=str(world),
        time_scale=10.0,
        key_file=str(key_file),
    )
    st = TopsideStation(config, ScaledClock(10.0))
    st.setup()
    stop = threading.Event()
    thread = threading.Thread(target=st.run, args=(stop,), daemon=True)
    thread.start()
    s = session(connect=[endpoint])
    fake = Edge(KEY, "vehicle")  # the vehicle's side of the secure edge, memory only

    class VehicleSealer:
        def seal(self, payload):
            return fake.seal("", payload)

    vehicle_sealer = VehicleSealer()
    jpeg = b"\xff\xd8\xff\xe0x\xff\xd9"

    def req(i):
        return codec.encode(
            LabelRequest(
                mission_id=M,
                image_id=i,
                stamp_s=1.0,
                north_m=0,
                east_m=0,
                cell_ix=0,
                cell_iy=1,
                jpeg=jpeg,
                selector="regret",
            )
        )

    try:
        key = topics.topside_in(M, topics.LABEL_REQUEST)
        hello = fake.seal("", codec.encode(Heartbeat(mission_id=M, node="vehicle", stamp_s=0.0, seq=0)), hello_ok=True)
        wait_for(
            lambda: (s.put(topics.topside_in(M, topics.HEARTBEAT), hello), st.edge.nonce == fake.nonce)[1],
            what="the station to hear the vehicle's hello",
        )
        fake.state.run = st.edge.run  # as the station's hello (bound to its nonce) would tell it

        def connected():
            s.put(key, vehicle_sealer.seal(req(1)))
            return 1 in st.core.requests

        wait_for(connected, what="a genuine request stored")
        time.sleep(0.2)
        duplicates = st.core.counters.duplicate_requests  # the connection loop's resends of request 1
        base = dict(st.refusals.counts)  # the connection loops' repeated hello and requests, refused as replays
        genuine = vehicle_sealer.seal(req(2))
        s.put(key, auth.seal(WRONG, auth.Sender.VEHICLE, auth.counter_at(time.time()), req(3)))  # forged
        s.put(key, req(4))  # unkeyed
        s.put(
            key,
            auth.seal(
                KEY,
                auth.Sender.TOPSIDE,
                auth.counter_at(time.time()),
                req(5),
                bound=auth.binding(st.edge.run, fake.nonce),
            ),
        )  # reflected
        s.put(key, genuine)
        s.put(key, genuine)  # replayed
        wait_for(lambda: st.refusals.total - sum(base.values()) >= 4 and 2 in st.core.requests, what="refusals counted")
        time.sleep(0.3)
        assert set(st.core.requests) == {1, 2}  # nothing forged reached the store or the operator
        assert {r: n - base[r] for r, n in st.refusals.counts.items()} == {
            "forged": 1,
            "replayed": 2,
            "unkeyed": 1,
            "malformed": 0,
            "other-run": 0,
            "future": 0,
        }
        assert st.core.counters.duplicate_requests == duplicates  # the replay never reached the core
    finally:
        stop.set()
        thread.join(10)
        st.shutdown()
        s.close()


def test_a_keyed_relay_drops_forgeries_before_airtime_and_carries_the_genuine(tmp_path, vehicle):
    """corobot link --key: the relay learns the run from the handshake it carries; a wrongly keyed label and
    an earlier run's genuine label never reach the vehicle network (counted as filtered), this run's do."""
    from corobot.link.relay import main as relay_main
    from corobot.link.relay_config import load_config

    key_file = tmp_path / "mission.key"
    write_key_file(key_file, KEY)
    tport = free_port()
    config = load_config(
        preset_name="lan",
        mission_id=M,
        time_scale=10.0,
        stats_period_s=0.5,
        vehicle_connect=[vehicle.endpoint],
        topside_listen=[f"tcp/127.0.0.1:{tport}"],
        key_file=str(key_file),
    )
    stop, holder = threading.Event(), []
    thread = threading.Thread(target=relay_main, args=(config, ScaledClock(10.0), stop, holder), daemon=True)
    thread.start()
    raw: list[bytes] = []
    sniffer = vehicle.session.declare_subscriber(
        topics.vehicle_in(M, topics.LABEL), lambda sample: raw.append(sample.payload.to_bytes())
    )
    topside = session(connect=[f"tcp/127.0.0.1:{tport}"])
    genuine = GenuineStation(vehicle.transport.edge.nonce)
    earlier = GenuineStation(vehicle.transport.edge.nonce)  # same key, same vehicle nonce, another run id
    earlier.edge.confirmed = True
    try:
        out_key = topics.topside_out(M, topics.LABEL)
        hb = Heartbeat(mission_id=M, node="vehicle", stamp_s=0.0, seq=0)

        def connected():  # the vehicle's hello up, the station's hello (a label) down: both through the relay
            vehicle.transport.publish(hb)
            topside.put(out_key, genuine.seal(codec.encode(label(100))))
            return vehicle.drain()

        wait_for(connected, 30, "the handshake and a genuine label through the relay")
        genuine.edge.confirmed = True
        forged = auth.seal(WRONG, auth.Sender.TOPSIDE, 7, codec.encode(label(102, False)))
        other_run = earlier.seal(codec.encode(label(103, False)))
        good = genuine.seal(codec.encode(label(101)))
        for data in (forged, other_run, good):
            topside.put(out_key, data)
        wait_for(lambda: good in raw, what="the genuine compact label delivered")
        time.sleep(0.3)
        assert forged not in raw and other_run not in raw  # dropped before the link: no airtime spent
        assert {m.image_id for m in vehicle.drain()} == {100, 101}
    finally:
        stop.set()
        thread.join(10)
        sniffer.undeclare()
        topside.close()
    assert holder[0].final_stats["filtered"].get("forged") == 2  # (+ "run unknown": hellos before the vehicle's)
