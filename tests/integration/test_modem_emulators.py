"""The Micro-Modem and Iridium drivers on real serial devices: each side's driver opens its pty with pyserial,
the emulated modems (sim/modems/water.py's WaterShell, in a thread) answer on the other end, and the channel
model carries what they transmit. Time runs scaled (the same ScaledClock for the water and the drivers) so an
Iridium round trip of about a minute of mission time takes a few wall seconds."""

from __future__ import annotations

import threading
import time

import pytest

serial = pytest.importorskip("serial")

from corobot.link.modems import DRIVERS  # noqa: E402
from corobot.link.presets import preset  # noqa: E402
from corobot.shared import auth  # noqa: E402
from corobot.shared.clock import ScaledClock  # noqa: E402
from corobot.sim.modems.water import WaterShell, build_water  # noqa: E402

SIDES = ("vehicle", "topside")
KEY = bytes(range(32))


class DriverOnPort:
    """One driver's shell: a pyserial port, read without blocking, and the driver's deadlines."""

    def __init__(self, name: str, side: str, path: str, tx, rx, clock, **kwargs) -> None:
        self.driver = DRIVERS[name](side=side, tx=tx, rx=rx, **kwargs)
        self.port = serial.Serial(path, 19200, timeout=0)
        self.clock = clock
        self.frames: list[bytes] = []
        self.errors: list[str] = []
        self.transmitted = 0
        self.outbox: list[list[bytes]] = []
        self._apply(self.driver.start(clock.now()))

    def _apply(self, out) -> None:
        if out.to_port:
            self.port.write(out.to_port)
        self.frames += out.frames
        self.errors += out.errors
        self.transmitted += out.transmitted

    def step(self) -> None:
        now = self.clock.now()
        data = self.port.read(4096)
        if data:
            self._apply(self.driver.feed(data, now))
        deadline = self.driver.next_deadline()
        if deadline is not None and deadline <= now:
            self._apply(self.driver.tick(now))
        if self.outbox and self.driver.ready(now):
            self._apply(self.driver.transmit(self.outbox.pop(0), now))

    def close(self) -> None:
        self.port.close()


@pytest.fixture
def field():
    """``open(name, preset, scale)`` -> {side: DriverOnPort}; everything is closed afterwards."""
    made = []

    def open_(name: str, preset_name: str, scale: float, **driver_kwargs):
        up, down = preset(preset_name)
        clock = ScaledClock(scale)
        shell = WaterShell(build_water(name, up, down, seed=1), clock)
        stop = threading.Event()
        thread = threading.Thread(target=shell.run, args=(stop,), kwargs={"poll_s": 0.01}, daemon=True)
        thread.start()
        sides = {}
        for side in SIDES:
            tx, rx = (up, down) if side == "vehicle" else (down, up)
            sides[side] = DriverOnPort(name, side, shell.paths[side], tx, rx, clock, **driver_kwargs)
        made.append((shell, stop, thread, sides))
        return sides, shell

    yield open_
    for shell, stop, thread, sides in made:
        for s in sides.values():
            s.close()
        stop.set()
        thread.join(5.0)
        shell.close()


def run_until(sides: dict, condition, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, {s: (d.frames, d.errors) for s, d in sides.items()}
        for d in sides.values():
            d.step()
        time.sleep(0.002)


# Scaled time shortens the drivers' command timeouts too: 10 mission s stay at least 1 wall s, so a loaded
# machine's late answer is not taken for a silent modem.
@pytest.mark.parametrize(
    "name, preset_name, scale, frames_up, frames_down",
    [
        ("micromodem", "whoi-psk5", 4.0, [bytes(range(256)), b"\x01" * 256, b"short"], [b"label"]),
        ("iridium", "iridium-sbd", 10.0, [bytes(range(256)) + bytes(82)], [bytes(range(256)) + bytes(12)]),
    ],
)
def test_frames_cross_both_ways_on_real_ptys(field, name, preset_name, scale, frames_up, frames_down):
    sides, shell = field(name, preset_name, scale, command_timeout_s=10.0)
    vehicle, topside = sides["vehicle"], sides["topside"]
    sealed = auth.seal(KEY, int(auth.Sender.TOPSIDE), 42, b"\x93label")
    run_until(
        sides, lambda: vehicle.driver.ready(vehicle.clock.now()) and topside.driver.ready(topside.clock.now()), 10.0
    )
    vehicle.outbox.append(frames_up)
    topside.outbox.append(frames_down)
    topside.outbox.append([sealed])
    run_until(
        sides, lambda: len(topside.frames) == len(frames_up) and len(vehicle.frames) == len(frames_down) + 1, 30.0
    )
    assert topside.frames == frames_up
    assert vehicle.frames == frames_down + [sealed]
    assert auth.open_(KEY, vehicle.frames[-1]).payload == b"\x93label"  # the tag still verifies
    assert vehicle.transmitted == 1 and topside.transmitted == 2
    assert vehicle.errors == [] and topside.errors == []
    assert shell.backlog_dropped == {"vehicle": 0, "topside": 0}


def test_garbage_on_the_line_is_answered_and_the_link_still_works(field):
    sides, shell = field("micromodem", "whoi-psk5", 4.0, command_timeout_s=10.0)
    vehicle, topside = sides["vehicle"], sides["topside"]
    run_until(sides, lambda: vehicle.driver.ready(vehicle.clock.now()), 10.0)
    vehicle.port.write(b"\x00\xff$CCCYC,1,2*00\r\nnoise\r\n$CCTXD,1,2,0,ABCD*00\r\n")  # what a bad cable sends
    run_until(sides, lambda: len(vehicle.errors) >= 3, 10.0)  # the modem's $CAERR lines, counted by the driver
    assert all("modem error" in e for e in vehicle.errors)
    vehicle.outbox.append([b"after the noise"])
    run_until(sides, lambda: topside.frames, 20.0)
    assert topside.frames == [b"after the noise"]


# -- the split link as it runs in the field, over these modems ------------------------------------


@pytest.mark.parametrize(
    "name, preset_name, scale", [("micromodem", "whoi-psk5", 4.0), ("iridium", "iridium-sbd", 5.0)]
)
def test_split_link_sides_over_emulated_modems(tmp_path, name, preset_name, scale):
    """Two ``corobot link --side`` (link.split.main, in threads) with this driver on real ptys, each on its own
    Zenoh network: a sealed label request crosses up and a sealed label down, and the modems report no errors."""
    pytest.importorskip("zenoh")
    from corobot.link.relay_config import load_config
    from corobot.link.split import main as split_main
    from corobot.link.split_config import SplitConfig
    from corobot.shared import codec, topics
    from tests.integration.test_relay_zenoh import M, Peer, free_port, label, label_request

    up, down = preset(preset_name)
    clock = ScaledClock(scale)
    shell = WaterShell(build_water(name, up, down, seed=1), clock)
    stop = threading.Event()
    water = threading.Thread(target=shell.run, args=(stop,), kwargs={"poll_s": 0.01}, daemon=True)
    water.start()
    ports = {side: free_port() for side in SIDES}
    threads, links, peers = [], [], []
    try:
        for side in SIDES:
            link = load_config(
                preset_name=preset_name,
                mission_id=M,
                stats_period_s=1.0,
                networks=(),
                stats_file=str(tmp_path / f"{side}-stats.json"),
                data_dir=str(tmp_path / side),
                **{f"{side}_listen": [f"tcp/127.0.0.1:{ports[side]}"]},
            )
            config = SplitConfig(link=link, side=side, modem=f"serial:{shell.paths[side]}", baud=19200, driver=name)
            t = threading.Thread(target=split_main, args=(config, clock, stop, links), daemon=True)
            t.start()
            threads.append(t)
        vehicle, topside = (Peer(f"tcp/127.0.0.1:{ports[s]}", [topics.mission_all(M)], clock) for s in SIDES)
        peers += [vehicle, topside]
        vehicle.stats(timeout_s=20.0)
        topside.stats(timeout_s=20.0)
        request = auth.Sealer(KEY, auth.Sender.VEHICLE).seal(codec.encode(label_request(7)))
        vehicle.put(topics.vehicle_out(M, "label_request"), request)
        _, _, payload = topside.wait_for(lambda it: it[1] == topics.topside_in(M, "label_request"), 30.0)
        assert payload == request
        answer = auth.Sealer(KEY, auth.Sender.TOPSIDE).seal(codec.encode(label(7)))
        topside.put(topics.topside_out(M, "label"), answer)
        _, _, payload = vehicle.wait_for(lambda it: it[1] == topics.vehicle_in(M, "label"), 30.0)
        assert payload == answer
        assert auth.open_(KEY, payload).payload == codec.encode(label(7))
        for peer in (vehicle, topside):
            stats = peer.stats(lambda s: s["mode"] == "split", 20.0)
            assert stats["modem"]["errors"] == 0, stats["modem"]
    finally:
        stop.set()
        for t in threads:
            t.join(10.0)
        for p in peers:
            p.close()
        water.join(5.0)
        shell.close()
