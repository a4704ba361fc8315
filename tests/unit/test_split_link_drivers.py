"""Contract every modem driver keeps with the split link (link/modems/base.py), run on each registered driver
with its own emulator and the water between (sim/modems/water.py): what the core relies on, checked the same
way for the transparent, Micro-Modem and Iridium drivers."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corobot.link.modems import DRIVERS
from corobot.link.modems.base import DriverOutput, ModemDriver
from corobot.link.presets import preset
from corobot.sim.modems.water import build_water

V, T = "vehicle", "topside"
#: Each driver at the presets its modem serves.
CASES = [
    ("transparent", "whoi-fsk0"),
    ("transparent", "whoi-psk5"),
    ("transparent", "iridium-sbd"),
    ("micromodem", "whoi-fsk0"),
    ("micromodem", "whoi-psk5"),
    ("iridium", "iridium-sbd"),
]


def make(driver: str, name: str, side: str = V) -> ModemDriver:
    up, down = preset(name)
    tx, rx = (up, down) if side == V else (down, up)
    return DRIVERS[driver](side=side, tx=tx, rx=rx)


class Pair:
    """Two drivers of one kind on the two ends of the emulated water, stepped in simulated time."""

    def __init__(self, driver: str, name: str) -> None:
        up, down = preset(name)
        self.water = build_water(driver, up, down, seed=1)
        self.drivers = {V: make(driver, name, V), T: make(driver, name, T)}
        self.now = 0.0
        self.received: dict[str, list[bytes]] = {V: [], T: []}
        self.transmitted = {V: 0, T: 0}
        self.errors: list[str] = []
        for side, d in self.drivers.items():
            self._take(side, d.start(0.0))

    def _take(self, side: str, out: DriverOutput) -> None:
        assert isinstance(out, DriverOutput)
        self.received[side] += out.frames
        self.transmitted[side] += out.transmitted
        self.errors += out.errors
        if out.to_port:
            for s, data in self.water.feed(side, out.to_port, self.now).items():
                self._take(s, self.drivers[s].feed(data, self.now))

    def run_until(self, t_end: float, until=lambda: False) -> None:
        while not until():
            times = [self.water.next_deadline(), *(d.next_deadline() for d in self.drivers.values())]
            future = [t for t in times if t is not None and t > self.now]
            t = min(future, default=math.inf)
            if t > t_end:
                break
            self.now = t
            for s, data in self.water.advance(t).items():
                self._take(s, self.drivers[s].feed(data, t))
            for side, d in self.drivers.items():
                self._take(side, d.tick(t))
        if not until():
            self.now = max(self.now, t_end)

    def wait_ready(self, side: str, limit_s: float = 600.0) -> None:
        self.run_until(self.now + limit_s, lambda: self.drivers[side].ready(self.now))
        assert self.drivers[side].ready(self.now), f"{side} driver never ready"


@pytest.mark.parametrize("driver, name", CASES)
def test_sizes_fit_the_link_and_nothing_before_start(driver, name):
    up, down = preset(name)
    for side, tx in ((V, up), (T, down)):
        d = make(driver, name, side)
        assert d.name == driver
        assert 8 <= d.frame_bytes <= tx.frame_bytes and 1 <= d.frames_per_transmission <= tx.frames_per_transmission
        assert not d.ready(0.0)  # not configured yet
        deadline = d.next_deadline()
        assert deadline is None or math.isfinite(deadline)


@pytest.mark.parametrize("driver, name", CASES)
def test_frames_cross_intact_both_ways_and_each_transmission_is_reported_done(driver, name):
    pair = Pair(driver, name)
    for n, side in enumerate((V, T, V)):
        far = T if side == V else V
        d = pair.drivers[side]
        pair.wait_ready(side)
        frames = [bytes([n + 1, i + 1]) * (d.frame_bytes // 2) for i in range(d.frames_per_transmission)]
        frames[-1] = frames[-1][: max(1, d.frame_bytes // 3)]  # frames keep their exact length
        before, done = len(pair.received[far]), pair.transmitted[side]
        pair._take(side, d.transmit(frames, pair.now))
        assert not d.ready(pair.now)  # one transmission at a time
        pair.run_until(
            pair.now + 900.0, lambda: len(pair.received[far]) >= before + len(frames) and pair.transmitted[side] > done
        )
        assert pair.received[far][before:] == frames
        assert pair.transmitted[side] == done + 1
    assert pair.errors == []


@pytest.mark.parametrize("driver, name", CASES)
@given(junk=st.lists(st.binary(max_size=120), max_size=12))
@settings(max_examples=40, deadline=None)
def test_whatever_the_port_says_never_raises(driver, name, junk):
    d = make(driver, name)
    d.start(0.0)
    for i, chunk in enumerate(junk):
        out = d.feed(chunk, float(i))
        assert isinstance(out, DriverOutput)
        assert all(isinstance(e, str) and "\n" not in e for e in out.errors)
        assert all(isinstance(f, bytes) for f in out.frames)
        d.tick(float(i))
