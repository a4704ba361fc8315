"""The link relay with real Zenoh peers on loopback: a fake vehicle and a fake topside, one network each.

Timing: delivery times are checked against the sans-IO model (a LinkSimulator
fed the same message on an idle link), in two parts. The shaping itself, in
the relay's own mission time: the model's delivery times given the relay's own
arrival stamps (its DEBUG "queued ... at" and "delivered ... model time"
records) must be exactly the relay's (1e-6 s). End to end, given the
publishers' stamps: nothing early, and late by at most the tolerance, which
covers Zenoh transit on loopback (two hops) and the relay loop's wake-up
jitter; it is stated in wall seconds (:data:`TOLERANCE_WALL_S`), converted
through the time scale, plus :data:`HANDOFFS` times the worst wake-up lateness
a plain thread saw on this machine during the test (:class:`WakeProbe`): on a
loaded machine the relay cannot be more punctual than the scheduler lets any
thread be, and a message passes that many threads on its way (the relay's
Zenoh receive thread, its loop, the peer's Zenoh thread, the peer's callback).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from corobot.link.presets import DEFAULT_QUEUES, preset  # noqa: E402
from corobot.link.relay import main as relay_main  # noqa: E402
from corobot.link.relay_config import load_config  # noqa: E402
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator  # noqa: E402
from corobot.shared import codec, topics  # noqa: E402
from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.shared.messages import Label, LabelRequest  # noqa: E402
from corobot.shared.zenoh_config import session_json5  # noqa: E402

M = "relaytest"
SCALE = 10.0
PRESET = "nanomodem"  # 640 bps, 64 B frames, 0.3 s per packet, 0.67 s one way: ~1.7 s per message
TOLERANCE_WALL_S = 0.025
HANDOFFS = 4  # threads a message waits for between a peer's put and the other peer's callback
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A fake vehicle or topside: one Zenoh peer session connected to the relay, recording what it hears."""

    def __init__(self, connect: str, keys: list[str], clock) -> None:
        self.clock = clock
        self.session = zenoh.open(zenoh.Config.from_json5(session_json5((), [connect])))
        self.heard: list[tuple[float, str, bytes]] = []
        self._cond = threading.Condition()
        self._subs = [self.session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample) -> None:
        t = self.clock.now()
        with self._cond:
            self.heard.append((t, str(sample.key_expr), sample.payload.to_bytes()))
            self._cond.notify_all()

    def put(self, key: str, payload: bytes) -> float:
        t = self.clock.now()
        self.session.put(key, payload)
        return t

    def wait_for(self, predicate, timeout_s: float = 10.0):
        """The first heard ``(t, key, payload)`` satisfying ``predicate``; fails after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for item in self.heard:
                    if predicate(item):
                        return item
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"nothing matching within {timeout_s} s; heard keys {sorted({k for _, k, _ in self.heard})}"
                    )
                self._cond.wait(left)

    def stats(self, predicate=lambda s: True, timeout_s: float = 10.0) -> dict:
        stats_key = topics.link_stats(M)
        _, _, payload = self.wait_for(lambda it: it[1] == stats_key and predicate(json.loads(it[2])), timeout_s)
        return json.loads(payload)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


class WakeProbe:
    """A thread asking to wake every 2 ms, keeping the worst lateness it saw (wall seconds): the scheduler's."""

    def __init__(self) -> None:
        self.worst_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            due = time.monotonic() + 0.002
            if self._stop.wait(0.002):
                return
            self.worst_s = max(self.worst_s, time.monotonic() - due)

    def close(self) -> float:
        self._stop.set()
        self._thread.join(5)
        return self.worst_s


class RelayRecords(logging.Handler):
    """The relay's own DEBUG records of each payload: (kind, side, mission s) queued and delivered."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.queued: list[tuple[str, str, float]] = []
        self.delivered: list[tuple[str, str, float]] = []

    def emit(self, record: logging.LogRecord) -> None:
        if not isinstance(record.msg, str):
            return
        if record.msg.startswith("queued %s from %s"):
            kind, side, _, t = record.args
            self.queued.append((kind, side, float(t)))
        elif record.msg.startswith("delivered %s to %s"):
            kind, side, _, t = record.args
            self.delivered.append((kind, side, float(t)))


@pytest.fixture
def relay_records():
    logger = logging.getLogger("corobot.link")
    handler, level = RelayRecords(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    yield handler
    logger.removeHandler(handler)
    logger.setLevel(level)


def label_request(image_id: int) -> LabelRequest:
    return LabelRequest(
        mission_id=M,
        image_id=image_id,
        stamp_s=1.0,
        north_m=3.0,
        east_m=4.0,
        cell_ix=1,
        cell_iy=2,
        jpeg=b"\xff\xd8" + bytes(range(20)),
        selector="regret",
        utility=0.5,
    )


def label(image_id: int) -> Label:
    return Label(mission_id=M, image_id=image_id, interesting=True, operator="tester", stamp_s=2.0)


def model_delay_s(payload: bytes, from_side: str) -> float:
    """Mission seconds from push to delivery of ``payload`` on an idle link, per the sans-IO model."""
    shadow = Shadow()
    shadow.push(from_side, payload, 0.0)
    return shadow.delivery_time(payload)


class Shadow:
    """The sans-IO model fed the same pushes at the same (publisher-stamped) times as the relay."""

    def __init__(self) -> None:
        from corobot.link.relay_core import relay_wire_options

        up, down = preset(PRESET)
        self.sim = LinkSimulator(
            up, down, DEFAULT_QUEUES, max_payload_bytes=codec.DEFAULT_MAX_BYTES, **relay_wire_options(M)
        )
        self.delivered: dict[bytes, float] = {}

    def push(self, from_side: str, payload: bytes, t: float) -> None:
        kind = topics.kind_of(codec.decode(payload)).value
        self.sim.push(from_side, kind, payload, now=max(t, self.sim.now))

    def delivery_time(self, payload: bytes) -> float:
        while payload not in self.delivered:
            t = self.sim.next_deadline()
            assert t is not None, "the model never delivers it"
            for t_arrive, _, msg in self.sim.run_until(t):
                self.delivered[msg.payload] = t_arrive
        return self.delivered[payload]


@pytest.fixture
def world(tmp_path):
    """A relay running in a thread, a fake vehicle and a fake topside connected to it."""
    vport, tport = free_port(), free_port()
    clock = ScaledClock(SCALE)
    config = load_config(
        preset_name=PRESET,
        mission_id=M,
        time_scale=SCALE,
        stats_period_s=1.0,
        stats_file=str(tmp_path / "stats.json"),
        vehicle_listen=[f"tcp/127.0.0.1:{vport}"],
        topside_listen=[f"tcp/127.0.0.1:{tport}"],
    )
    stop = threading.Event()
    holder: list = []
    result: dict = {}
    thread = threading.Thread(
        target=lambda: result.setdefault("rc", relay_main(config, clock, stop, holder)), daemon=True
    )
    thread.start()
    vehicle = Peer(f"tcp/127.0.0.1:{vport}", [topics.vehicle_in_all(M), topics.link_stats(M)], clock)
    topside = Peer(f"tcp/127.0.0.1:{tport}", [topics.topside_in_all(M), topics.link_stats(M)], clock)
    vehicle.stats()  # connected: the relay's periodic stats reach both sides
    topside.stats()
    w = {
        "clock": clock,
        "vehicle": vehicle,
        "topside": topside,
        "stop": stop,
        "thread": thread,
        "relay": holder,
        "result": result,
        "stats_file": tmp_path / "stats.json",
    }
    yield w
    stop.set()
    thread.join(10.0)
    vehicle.close()
    topside.close()


def test_label_request_up_and_label_down_after_the_shaped_delay(world, relay_records):
    """Each message arrives when the model says, given the same pushes at the same times.

    The link is half duplex: after each label the vehicle's link ack occupies the
    water for ~1 s, which the next label request must wait for -- the model knows.
    """
    vehicle, topside = world["vehicle"], world["topside"]
    probe = WakeProbe()
    shadow, own = Shadow(), Shadow()  # fed the publishers' stamps / the relay's own arrival stamps
    errors, own_model = [], []
    for image_id in range(3):
        lr = codec.encode(label_request(image_id))
        t_pub = vehicle.put(topics.vehicle_out(M, "label_request"), lr)
        shadow.push(VEHICLE, lr, t_pub)
        t_in, key, payload = topside.wait_for(lambda it, lr=lr: it[1].endswith("/in/label_request") and it[2] == lr)
        assert key == topics.topside_in(M, "label_request") and codec.decode(payload) == label_request(image_id)
        errors.append(t_in - shadow.delivery_time(lr))
        own.push(VEHICLE, lr, relay_records.queued[-1][2])
        own_model.append(own.delivery_time(lr))

        lb = codec.encode(label(image_id))
        t_pub = topside.put(topics.topside_out(M, "label"), lb)
        shadow.push(TOPSIDE, lb, t_pub)
        t_in, key, payload = vehicle.wait_for(lambda it, lb=lb: it[1] == topics.vehicle_in(M, "label") and it[2] == lb)
        assert codec.decode(payload) == label(image_id)
        errors.append(t_in - shadow.delivery_time(lb))
        own.push(TOPSIDE, lb, relay_records.queued[-1][2])
        own_model.append(own.delivery_time(lb))
    scheduler_s = probe.close()
    # the shaping, in the relay's own mission time: what it queued when, delivered when the model says
    assert [(k, s) for k, s, _ in relay_records.queued] == [("label_request", VEHICLE), ("label", TOPSIDE)] * 3
    delivered = [(k, s, t) for k, s, t in relay_records.delivered if k in ("label_request", "label")]
    assert [(k, s) for k, s, _ in delivered] == [("label_request", TOPSIDE), ("label", VEHICLE)] * 3
    assert [t for _, _, t in delivered] == pytest.approx(own_model, abs=1e-6)
    wall_errors_ms = [1000 * e / SCALE for e in errors]
    tolerance_s = (TOLERANCE_WALL_S + HANDOFFS * scheduler_s) * SCALE
    print(
        f"\ndelivery time - model, wall ms: {', '.join(f'{e:.2f}' for e in wall_errors_ms)}; "
        f"worst thread wake-up lateness {1000 * scheduler_s:.1f} ms"
    )
    # nothing arrives early (the model is a lower bound), and lateness stays within the tolerance
    assert all(e > -1e-3 for e in errors), wall_errors_ms
    assert max(errors) < tolerance_s, (wall_errors_ms, scheduler_s)
    assert model_delay_s(codec.encode(label_request(0)), VEHICLE) > 1.5  # the delay was really shaped

    # the vehicle's link acks of the labels come back too (a second or so after the last label)
    stats = vehicle.stats(lambda s: s["directions"]["down"]["sent"]["messages_acked"] == 3)
    assert stats["directions"]["up"]["offered"]["by_class"]["label_request"]["messages"] == 3
    assert stats["directions"]["up"]["delivered"]["messages"] == 3
    assert stats["directions"]["down"]["delivered"]["messages"] == 3
    lag = stats["directions"]["up"]["delivery_lag_s"]
    print(
        f"relay loop lag (publish - model), wall ms: mean {1000 * lag['mean'] / SCALE:.2f}, "
        f"max {1000 * lag['max'] / SCALE:.2f}"
    )
    assert lag["n"] == 3 and lag["max"] < tolerance_s
    assert stats["time_scale"] == SCALE and 0 < stats["directions"]["up"]["utilisation"] < 1


def test_garbage_on_every_key_does_not_stop_it(world):
    vehicle, topside = world["vehicle"], world["topside"]
    junk = [b"", b"\x00", b"\xff" * 40, codec.encode(label(1))[:-2], b"\x93\x01\x63\x00"]
    n = 0
    for kind in sorted(topics.VEHICLE_TO_TOPSIDE):
        for j in junk:
            vehicle.put(topics.vehicle_out(M, kind), j)
            n += 1
    for kind in sorted(topics.TOPSIDE_TO_VEHICLE):
        for j in junk:
            topside.put(topics.topside_out(M, kind), j)
            n += 1
    vehicle.put(f"corobot/{M}/vehicle/out/label", codec.encode(label(1)))  # label never goes up
    topside.put(topics.topside_out(M, "command"), codec.encode(label(1)))  # a Label on the command key
    n += 2
    # ... and good messages still go through, both ways
    lr = codec.encode(label_request(7))
    vehicle.put(topics.vehicle_out(M, "label_request"), lr)
    topside.wait_for(lambda it: it[2] == lr)
    lb = codec.encode(label(7))
    topside.put(topics.topside_out(M, "label"), lb)
    vehicle.wait_for(lambda it: it[2] == lb)
    stats = topside.stats(
        lambda s: s["malformed_received"] == n and s["directions"]["down"]["delivered"]["messages"] == 1
    )
    assert stats["rejected"][VEHICLE]["by_reason"]["undecodable"] == len(junk) * len(topics.VEHICLE_TO_TOPSIDE)
    assert stats["rejected"][VEHICLE]["by_reason"]["bad_key"] == 1
    assert stats["rejected"][TOPSIDE]["by_reason"]["wrong_kind"] == 1
    # garbage never reached the link: only the good message's bytes were offered and sent
    assert stats["directions"]["up"]["offered"]["messages"] == 1
    assert stats["directions"]["up"]["sent"]["payload_bytes"] == len(lr)
    # nothing but good messages came out
    assert [p for _, k, p in topside.heard if "/in/" in k] == [lr]
    assert world["thread"].is_alive()


def test_final_stats_published_and_written_at_shutdown(world):
    vehicle, topside = world["vehicle"], world["topside"]
    lr = codec.encode(label_request(1))
    vehicle.put(topics.vehicle_out(M, "label_request"), lr)
    topside.wait_for(lambda it: it[2] == lr)
    world["stop"].set()
    world["thread"].join(10.0)
    assert not world["thread"].is_alive() and world["result"]["rc"] == 0
    final = topside.stats(lambda s: s["final"], timeout_s=5.0)
    assert vehicle.stats(lambda s: s["final"], timeout_s=5.0) == final
    written = json.loads(world["stats_file"].read_text())
    assert written == final
    up = written["directions"]["up"]
    assert up["delivered"]["messages"] == 1 and up["offered"]["bytes"] == len(lr)
    assert written["preset"] == PRESET and written["mission_id"] == M
    assert set(up["queue_depth"]) == set(DEFAULT_QUEUES)


@pytest.mark.system
def test_subprocess_relay_stopped_with_sigint(tmp_path):
    vport, tport = free_port(), free_port()
    stats_file = tmp_path / "final.json"
    cmd = [
        sys.executable,
        "-m",
        "corobot",
        "link",
        "--preset",
        "lan",
        "--latency-s",
        "0.2",
        "--mission",
        M,
        "--time-scale",
        "2",
        "--stats-period-s",
        "0.2",
        "--stats-file",
        str(stats_file),
        "--vehicle-listen",
        f"tcp/127.0.0.1:{vport}",
        "--topside-listen",
        f"tcp/127.0.0.1:{tport}",
        "--log-dir",
        str(tmp_path / "logs"),
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    clock = ScaledClock(2.0)
    vehicle = topside = None
    try:
        vehicle = Peer(f"tcp/127.0.0.1:{vport}", [topics.vehicle_in_all(M), topics.link_stats(M)], clock)
        topside = Peer(f"tcp/127.0.0.1:{tport}", [topics.topside_in_all(M), topics.link_stats(M)], clock)
        vehicle.stats(timeout_s=20.0)
        topside.stats(timeout_s=20.0)
        vehicle.put(topics.vehicle_out(M, "label_request"), b"garbage")
        lr = codec.encode(label_request(2))
        t_pub = vehicle.put(topics.vehicle_out(M, "label_request"), lr)
        t_in, _, _ = topside.wait_for(lambda it: it[2] == lr)
        assert t_in - t_pub >= 0.2  # the latency override, in mission seconds
        lb = codec.encode(label(2))
        topside.put(topics.topside_out(M, "label"), lb)
        vehicle.wait_for(lambda it: it[2] == lb)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        final = json.loads(stats_file.read_text())
        assert final["final"] and final["preset"] == "lan" and final["malformed_received"] == 1
        assert final["directions"]["up"]["delivered"]["messages"] == 1
        assert final["directions"]["down"]["delivered"]["messages"] == 1
        assert "link stopped" in (tmp_path / "logs" / "link.log").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in (vehicle, topside):
            if p is not None:
                p.close()


@pytest.mark.system
def test_a_sigusr1_blacks_the_relay_out_for_the_flags_seconds_from_then(tmp_path):
    """``--blackout-on-signal 4``: a label request offered inside the logged window arrives only after its
    end (on the relay's clock), and one before the signal crosses at once."""
    import re

    vport, tport = free_port(), free_port()
    cmd = [
        sys.executable,
        "-m",
        "corobot",
        "link",
        "--preset",
        "lan",
        "--mission",
        M,
        "--time-scale",
        "2",
        "--stats-period-s",
        "0.2",
        "--blackout-on-signal",
        "4",
        "--log-dir",
        str(tmp_path / "logs"),
        "--vehicle-listen",
        f"tcp/127.0.0.1:{vport}",
        "--topside-listen",
        f"tcp/127.0.0.1:{tport}",
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    clock = ScaledClock(2.0)
    vehicle = topside = None
    log_path = tmp_path / "logs" / "link.log"
    try:
        vehicle = Peer(f"tcp/127.0.0.1:{vport}", [topics.vehicle_in_all(M), topics.link_stats(M)], clock)
        topside = Peer(f"tcp/127.0.0.1:{tport}", [topics.topside_in_all(M), topics.link_stats(M)], clock)
        vehicle.stats(timeout_s=20.0)
        before = codec.encode(label_request(1))
        vehicle.put(topics.vehicle_out(M, "label_request"), before)
        topside.wait_for(lambda it: it[2] == before)
        proc.send_signal(signal.SIGUSR1)
        deadline, window = time.monotonic() + 20, None
        while window is None and time.monotonic() < deadline:
            m = re.search(r"blackout on SIGUSR1: both directions from ([0-9.]+) to ([0-9.]+) s", log_path.read_text())
            window = (float(m.group(1)), float(m.group(2))) if m else time.sleep(0.02)
        assert window is not None and window[1] - window[0] == pytest.approx(4.0, abs=1e-3)
        during = codec.encode(label_request(2))
        vehicle.put(topics.vehicle_out(M, "label_request"), during)
        # the relay's own clock, in its stats: the request crosses in the first report after the window
        stats = topside.stats(lambda s: s["directions"]["up"]["delivered"]["messages"] == 2, timeout_s=30.0)
        assert stats["time_s"] >= window[1], (stats["time_s"], window)
        early = [
            s
            for t, k, s in topside.heard
            if k == topics.link_stats(M)
            and json.loads(s)["directions"]["up"]["delivered"]["messages"] == 2
            and json.loads(s)["time_s"] < window[1]
        ]
        assert early == []  # never delivered inside the blackout
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in (vehicle, topside):
            if p is not None:
                p.close()


def test_the_blackout_on_signal_flag_is_checked():
    from corobot.shared.errors import ConfigError

    with pytest.raises(ConfigError, match="blackout_on_signal_s"):
        load_config(
            preset_name="lan",
            mission_id=M,
            blackout_on_signal_s=0.0,
            vehicle_listen=("tcp/127.0.0.1:1",),
            topside_listen=("tcp/127.0.0.1:2",),
        ).validate()


def test_exit_after_s_stops_the_relay_with_status_0(tmp_path):
    config = load_config(
        preset_name="lan",
        mission_id=M,
        time_scale=SCALE,
        exit_after_s=2.0,
        stats_file=str(tmp_path / "s.json"),
        vehicle_listen=[f"tcp/127.0.0.1:{free_port()}"],
        topside_listen=[f"tcp/127.0.0.1:{free_port()}"],
    )
    clock = ScaledClock(SCALE)
    started = clock.now()
    assert relay_main(config, clock) == 0
    assert 2.0 <= clock.now() - started < 2.0 + 2.0 * SCALE  # stopped on time, within 2 s wall of it
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["final"] and stats["elapsed_s"] >= 2.0


def test_a_restarted_relay_resumes_its_mission_time_and_counters(tmp_path):
    """--data: the second run's clock goes on from the first's, and its final stats cover both runs."""
    data, stats_file = tmp_path / "link", tmp_path / "link-stats.json"
    finals = []
    for image_id in (1, 2):
        vport, tport = free_port(), free_port()
        config = load_config(
            preset_name=PRESET,
            mission_id=M,
            time_scale=SCALE,
            stats_period_s=1.0,
            stats_file=str(stats_file),
            data_dir=str(data),
            vehicle_listen=[f"tcp/127.0.0.1:{vport}"],
            topside_listen=[f"tcp/127.0.0.1:{tport}"],
        )
        stop, holder, result = threading.Event(), [], {}
        thread = threading.Thread(
            target=lambda: result.setdefault("rc", relay_main(config, None, stop, holder)), daemon=True
        )
        thread.start()
        peer_clock = ScaledClock(SCALE)
        vehicle = Peer(f"tcp/127.0.0.1:{vport}", [topics.vehicle_in_all(M), topics.link_stats(M)], peer_clock)
        topside = Peer(f"tcp/127.0.0.1:{tport}", [topics.topside_in_all(M), topics.link_stats(M)], peer_clock)
        try:
            vehicle.stats()
            topside.stats()
            lr = codec.encode(label_request(image_id))
            vehicle.put(topics.vehicle_out(M, "label_request"), lr)
            topside.wait_for(lambda it: it[2] == lr)
        finally:
            stop.set()
            thread.join(10.0)
            vehicle.close()
            topside.close()
        assert result["rc"] == 0
        finals.append((holder[0].start_s, json.loads(stats_file.read_text())))
    (start1, first), (start2, second) = finals
    assert start2 >= first["time_s"] - 2.0 * SCALE  # resumed (at most one clock-saving period lost), not at 0
    assert start2 > start1 and second["time_s"] > first["time_s"]
    assert second["restarts"] == 1 and first["restarts"] == 0
    up = second["directions"]["up"]
    assert up["offered"]["messages"] == 2 and up["delivered"]["messages"] == 2
    assert second["elapsed_s"] >= first["elapsed_s"] + (second["time_s"] - start2) - 1e-6
    saved = json.loads((data / "counters.json").read_text())  # the schema of shared/counters_file.py
    assert saved["counters"] == second and saved["process"] == "link" and saved["restarts"] == 1
    assert json.loads((data / "clock.json").read_text())["mission_time_s"] >= second["time_s"]
