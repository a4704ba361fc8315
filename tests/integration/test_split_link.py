"""The split link as it runs in the field: a vehicle-side and a topside-side ``corobot link --side``, each
on its own Zenoh network, each talking to an emulated modem on a real pty, the emulated water between
(sim/modems/water.py). A sealed label request crosses up and a label crosses down; the two networks
never meet. Timing is checked against the relay's model (LinkSimulator) fed the same messages."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("serial")

from corobot.link.presets import DEFAULT_QUEUES, preset  # noqa: E402
from corobot.link.relay_config import load_config  # noqa: E402
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator  # noqa: E402
from corobot.link.split import main as split_main  # noqa: E402
from corobot.link.split_config import SplitConfig  # noqa: E402
from corobot.shared import auth, codec, topics  # noqa: E402
from corobot.shared.clock import MonotonicClock  # noqa: E402
from corobot.sim.modems.water import WaterShell, build_water  # noqa: E402
from tests.integration.test_relay_zenoh import Peer, free_port  # noqa: E402

M = "relaytest"  # Peer.stats reads this mission's stats key
PRESET = "nanomodem"  # 640 bps, 64 B frames: a request is two transmissions, a label one; ~4 s in all
KEY = bytes(range(32))
ROOT = Path(__file__).resolve().parents[2]
TOLERANCE_S = 0.15  # Zenoh on loopback twice, two pty hops, three loops' wake-ups


def label_request(image_id: int) -> bytes:
    from tests.integration.test_relay_zenoh import label_request as lr

    return codec.encode(lr(image_id))


def label(image_id: int) -> bytes:
    from tests.integration.test_relay_zenoh import label as lb

    return codec.encode(lb(image_id))


class Water:
    """The emulated modems on two pty pairs, in a thread."""

    def __init__(self, driver: str = "transparent", name: str = PRESET, seed: int = 1) -> None:
        up, down = preset(name)
        self.shell = WaterShell(build_water(driver, up, down, seed=seed))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.shell.run, args=(self.stop,), kwargs={"poll_s": 0.02}, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.shell.close()


def side_config(
    side: str, device: str, port: int, tmp_path: Path, driver: str = "transparent", name: str = PRESET, **split: object
) -> SplitConfig:
    link = load_config(
        preset_name=name,
        mission_id=M,
        stats_period_s=1.0,
        networks=(),
        stats_file=str(tmp_path / f"{side}-stats.json"),
        data_dir=str(tmp_path / side),
        **{f"{side}_listen": [f"tcp/127.0.0.1:{port}"]},
    )
    return SplitConfig(link=link, side=side, modem=f"serial:{device}", baud=19200, driver=driver, **split)


@pytest.fixture
def field(tmp_path):
    yield from _field(tmp_path, "transparent", PRESET)


@pytest.fixture(params=[("transparent", PRESET), ("micromodem", "whoi-psk5")], ids=lambda p: f"{p[0]}-{p[1]}")
def any_field(request, tmp_path):
    """The crossing test runs with every driver; the rest with the transparent one (keeps the suite short)."""
    yield from _field(tmp_path, *request.param)


def _field(tmp_path, driver: str, name: str, **split: object):
    water = Water(driver, name)
    clock = MonotonicClock()
    stop = threading.Event()
    links, threads, results = [], [], {}
    ports = {VEHICLE: free_port(), TOPSIDE: free_port()}
    for side in (VEHICLE, TOPSIDE):
        config = side_config(side, water.shell.paths[side], ports[side], tmp_path, driver, name, **split)
        t = threading.Thread(
            target=lambda c=config, s=side: results.setdefault(s, split_main(c, clock, stop, links)), daemon=True
        )
        t.start()
        threads.append(t)
    vehicle = Peer(f"tcp/127.0.0.1:{ports[VEHICLE]}", [topics.mission_all(M)], clock)
    topside = Peer(f"tcp/127.0.0.1:{ports[TOPSIDE]}", [topics.mission_all(M)], clock)
    vehicle.stats()  # each side's split link publishes its stats on its own network: connected
    topside.stats()
    yield {
        "vehicle": vehicle,
        "topside": topside,
        "water": water,
        "stop": stop,
        "threads": threads,
        "links": links,
        "results": results,
        "tmp": tmp_path,
        "preset": name,
        "driver": driver,
    }
    stop.set()
    for t in threads:
        t.join(10.0)
    vehicle.close()
    topside.close()
    water.close()


def model_time(
    pushes: list[tuple[str, bytes, float]], payload: bytes, name: str = PRESET, driver: str = "transparent"
) -> float:
    """When the relay's model delivers ``payload`` given the same pushes at the same times (in the wire format
    of ``driver``'s frames: a CRC on each but over a modem that checks its frames, link.wire)."""
    from corobot.link.modems import DRIVERS
    from corobot.link.relay_core import relay_wire_options

    up, down = preset(name)
    checks = DRIVERS[driver](side="vehicle", tx=up, rx=down).checks_integrity
    options = relay_wire_options(M, frame_crc=not checks)
    sim = LinkSimulator(up, down, DEFAULT_QUEUES, max_payload_bytes=codec.DEFAULT_MAX_BYTES, **options)
    for side, data, t in pushes:
        msg = codec.decode(auth.peel(data) if auth.is_sealed(data) else data)
        sim.push(side, topics.kind_of(msg).value, data, now=t)
    while True:
        t = sim.next_deadline()
        assert t is not None, "the model never delivers it"
        for t_arrive, _, msg in sim.run_until(t):
            if msg.payload == payload:
                return t_arrive


def test_label_request_up_and_label_down_over_emulated_modems(any_field):
    field = any_field
    vehicle, topside = field["vehicle"], field["topside"]
    sealed_request = auth.Sealer(KEY, auth.Sender.VEHICLE).seal(label_request(7))
    t0 = vehicle.put(topics.vehicle_out(M, "label_request"), sealed_request)
    t_up, key, payload = topside.wait_for(lambda it: it[1] == topics.topside_in(M, "label_request"), 20.0)
    assert payload == sealed_request  # the envelope crossed unchanged
    assert auth.open_(KEY, payload).payload == label_request(7)

    sealed_label = auth.Sealer(KEY, auth.Sender.TOPSIDE).seal(label(7))
    t1 = topside.put(topics.topside_out(M, "label"), sealed_label)
    t_down, key, payload = vehicle.wait_for(lambda it: it[1] == topics.vehicle_in(M, "label"), 20.0)
    assert payload == sealed_label

    pushes = [(VEHICLE, sealed_request, 0.0), (TOPSIDE, sealed_label, t1 - t0)]
    up_model = model_time(pushes[:1], sealed_request, field["preset"], field["driver"])
    down_model = model_time(pushes, sealed_label, field["preset"], field["driver"]) - (t1 - t0)
    print(
        f"\n{field['driver']} split link over ptys at {field['preset']}: "
        f"up {t_up - t0:.3f} s (model {up_model:.3f}), "
        f"down {t_down - t1:.3f} s (model {down_model:.3f})"
    )
    assert up_model > 2.0  # shaped (nanomodem: two 64 B packets, 0.3 s each + 0.67 s; psk5: 3 s per packet)
    assert up_model - 0.01 < t_up - t0 < up_model + TOLERANCE_S
    assert down_model - 0.01 < t_down - t1 < down_model + TOLERANCE_S

    # Only modem frames crossed: neither network ever carried a key of the other side's.
    assert not [k for _, k, _ in vehicle.heard if k.startswith(f"corobot/{M}/topside/")]
    assert not [k for _, k, _ in topside.heard if k.startswith(f"corobot/{M}/vehicle/")]

    # Each side's stats, on its own network, in the relay's layout (the vehicle reads directions.up.queued).
    v = vehicle.stats(
        lambda s: (
            s["directions"]["down"]["delivered"]["messages"] == 1
            and s["directions"]["up"]["sent"]["transmissions"] >= 2
        )
    )  # its link ack of the label went too
    assert v["mode"] == "split" and v["side"] == VEHICLE and v["directions"]["up"]["queued"] == 0
    assert v["directions"]["up"]["offered"]["by_class"]["label_request"]["messages"] == 1
    t = topside.stats(lambda s: s["directions"]["down"]["sent"]["messages_acked"] == 1)
    assert t["side"] == TOPSIDE and t["directions"]["up"]["delivered"]["messages"] == 1
    assert t["modem"]["errors"] == 0 and t["modem"]["foreign_frames"] == 0


def test_garbage_on_a_zenoh_key_is_rejected_and_the_link_goes_on(field):
    vehicle, topside = field["vehicle"], field["topside"]
    for junk in (b"", b"\x00" * 100, b"\x93\x01\x02", bytes(range(256))):
        vehicle.put(topics.vehicle_out(M, "label_request"), junk)
    vehicle.put(topics.vehicle_out(M, "label_request"), label_request(1))
    t, key, payload = topside.wait_for(lambda it: it[1] == topics.topside_in(M, "label_request"), 20.0)
    assert payload == label_request(1)
    v = vehicle.stats(lambda s: s["malformed_received"] >= 4)
    assert v["rejected"][VEHICLE]["by_reason"] == {"undecodable": 4}


def test_line_noise_on_the_serial_port_is_counted_and_the_link_goes_on(field):
    import random

    rng = random.Random(5)
    noise = bytes(rng.randrange(256) for _ in range(3000)) + b"\x00" + bytes([0x05, 0x01, 0x00])
    field["water"].shell.inject(VEHICLE, noise)  # what a modem says when the cable is bad
    field["topside"].put(topics.topside_out(M, "label"), label(9))
    field["vehicle"].wait_for(lambda it: it[1] == topics.vehicle_in(M, "label") and it[2] == label(9), 20.0)
    v = field["vehicle"].stats(lambda s: s["directions"]["down"]["delivered"]["messages"] == 1)
    assert v["modem"]["errors"] > 0  # bad COBS packets and the runaway run, counted, not raised
    assert all(t.is_alive() for t in field["threads"])


def test_final_stats_written_and_counters_kept_for_a_restart(field):
    field["vehicle"].put(topics.vehicle_out(M, "label_request"), label_request(2))
    field["topside"].wait_for(lambda it: it[1] == topics.topside_in(M, "label_request"), 20.0)
    field["stop"].set()
    for t in field["threads"]:
        t.join(10.0)
    assert field["results"] == {VEHICLE: 0, TOPSIDE: 0}
    final = json.loads((field["tmp"] / "vehicle-stats.json").read_text())
    assert final["final"] and final["directions"]["up"]["offered"]["messages"] == 1
    saved = json.loads((field["tmp"] / VEHICLE / "counters.json").read_text())
    assert saved["process"] == "link-vehicle" and saved["extra"]["side"] == VEHICLE  # shared/counters_file.py
    assert saved["counters"]["next_wire_id"] == final["next_wire_id"] == 1


def test_a_missing_modem_is_one_line_and_status_1(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "corobot",
            "link",
            "--side",
            "vehicle",
            "--modem",
            f"serial:{tmp_path}/nope",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 1, proc.stderr
    [line] = proc.stderr.strip().splitlines()[-1:]
    assert "cannot open the modem at serial:" in line and "--modem" in line and "Traceback" not in proc.stderr


@pytest.mark.system
def test_the_commands_as_typed_modem_water_and_two_split_links(tmp_path):
    """corobot modem-water, corobot link --side vehicle / topside as separate processes; SIGINT stops all three."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    water = subprocess.Popen(
        [sys.executable, "-m", "corobot", "modem-water", "--driver", "transparent", "--preset", PRESET],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )
    procs = [water]
    try:
        paths = {}
        for _ in range(2):
            line = water.stdout.readline()
            side, _, path = line.strip().partition(" modem: ")
            paths[side] = path
        assert set(paths) == {VEHICLE, TOPSIDE} and all(os.path.exists(p) for p in paths.values())
        ports = {VEHICLE: free_port(), TOPSIDE: free_port()}
        for side in (VEHICLE, TOPSIDE):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "corobot",
                        "link",
                        "--side",
                        side,
                        "--modem",
                        f"serial:{paths[side]}",
                        "--driver",
                        "transparent",
                        "--preset",
                        PRESET,
                        "--mission",
                        M,
                        "--stats-period-s",
                        "1",
                        "--listen",
                        f"tcp/127.0.0.1:{ports[side]}",
                        "--stats-file",
                        str(tmp_path / f"{side}.json"),
                    ],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                    cwd=ROOT,
                    env=env,
                )
            )
        clock = MonotonicClock()
        vehicle = Peer(f"tcp/127.0.0.1:{ports[VEHICLE]}", [topics.mission_all(M)], clock)
        topside = Peer(f"tcp/127.0.0.1:{ports[TOPSIDE]}", [topics.mission_all(M)], clock)
        try:
            vehicle.stats(timeout_s=30.0)
            topside.stats(timeout_s=30.0)
            vehicle.put(topics.vehicle_out(M, "label_request"), label_request(5))
            topside.wait_for(
                lambda it: it[1] == topics.topside_in(M, "label_request") and it[2] == label_request(5), 20.0
            )
            topside.put(topics.topside_out(M, "label"), label(5))
            vehicle.wait_for(lambda it: it[1] == topics.vehicle_in(M, "label") and it[2] == label(5), 20.0)
            topside.stats(lambda s: s["directions"]["down"]["sent"]["messages_acked"] == 1, 20.0)  # link ack back
        finally:
            vehicle.close()
            topside.close()
        for p in procs[1:] + procs[:1]:
            p.send_signal(signal.SIGINT)
            _, err = p.communicate(timeout=20)
            assert p.returncode == 0, err
        for side in (VEHICLE, TOPSIDE):
            final = json.loads((tmp_path / f"{side}.json").read_text())
            assert final["final"] and final["side"] == side
        assert json.loads((tmp_path / "topside.json").read_text())["directions"]["down"]["sent"]["messages_acked"] == 1
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)
