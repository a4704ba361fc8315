"""``corobot modem-water``: two emulated modems on two real pty pairs, with the channel model between them.

Theory of operation
-------------------
For a rehearsal of the split link (``corobot link --side ... --modem ...``) a
driver must talk to a serial device as it would in the field. This command
makes two pseudo-terminals, one per side, runs a modem emulator
(:data:`sim.modems.EMULATORS`) on the far end of each, and joins the two
emulators through the very channel model the relay uses
(:class:`link.channel.Link` at a :mod:`link.presets` preset: bit rate, frames,
per-packet overhead, range delay, loss, blackouts, half duplex). It prints the
two device paths, e.g.::

    vehicle modem: /dev/pts/5
    topside modem: /dev/pts/6

:class:`Water` is the sans-IO core: bytes a driver wrote to its port go to
:meth:`Water.feed`, and what comes back is bytes for each side's port; time
moves by :meth:`Water.advance`. A transmission an emulator hands over goes into
its channel at once if the channel can take it; otherwise it waits, in order,
until this side's transmitter is free and no other transmission occupies a
half-duplex medium (as a modem holds a packet until the medium is quiet; when
both sides wait, the one that transmitted less recently goes first, as in
:class:`link.simulator.LinkSimulator`). One that would start in a blackout is
lost (``lost_in_blackout``): a modem cannot know the water is deaf. Loss
seeds are drawn from ``seed`` exactly as the relay draws them, so the same
frames meet the same losses.

:class:`WaterShell` runs a :class:`Water` on two pty pairs in wall time (one
thread, a selector over the two master ends). The slave ends are put in raw
mode (no echo, no line editing) and held open, so a driver may close and
reopen its device. Writes that the driver does not read pile up to
``max_backlog_bytes`` per side; beyond that they are dropped and counted.

:class:`SimulatedSplitLink` puts both split-link halves (:class:`link.split_core.SplitCore`
with their real drivers) on the two ends of a :class:`Water` in one process and
simulated time: the split link's counterpart of :class:`link.simulator.LinkSimulator`,
for tests and ``benchmarks/bench_split_link.py``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import errno
import logging
import math
import os
import selectors
import sys
import threading
import tty
from typing import Any

import numpy as np

from corobot.link.channel import ChannelConfig, Link
from corobot.link.simulator import SIDES, TOPSIDE, VEHICLE
from corobot.sim.modems.base import EmulatorOutput, ModemEmulator

log = logging.getLogger("corobot.modem_water")


class Water:
    """Two modem emulators joined by a :class:`~link.channel.Link`. See the module docstring."""

    def __init__(
        self,
        emulators: dict[str, ModemEmulator],
        up: ChannelConfig,
        down: ChannelConfig,
        *,
        seed: int | None = None,
        start_s: float = 0.0,
    ) -> None:
        up.validate()
        down.validate()
        if seed is not None:  # the relay's derivation (link.simulator.LinkSimulator): same seed, same losses
            up_seq, down_seq = np.random.SeedSequence(seed).spawn(2)
            up = dataclasses.replace(up, seed=int(up_seq.generate_state(1)[0]))
            down = dataclasses.replace(down, seed=int(down_seq.generate_state(1)[0]))
        self.link = Link(up, down)
        self.emulators = {side: emulators[side] for side in SIDES}
        self._tx = {VEHICLE: self.link.up, TOPSIDE: self.link.down}
        self._rx = {TOPSIDE: self.link.up, VEHICLE: self.link.down}
        self._pending: dict[str, collections.deque[tuple[float, list[bytes]]]] = {
            s: collections.deque() for s in SIDES
        }  # (handed over at, frames)
        self._leaving: dict[str, collections.deque[float]] = {s: collections.deque() for s in SIDES}
        self._last_start = {s: -math.inf for s in SIDES}
        self.now = float(start_s)
        self.stats = {s: {"transmissions": 0, "deferred": 0, "lost_in_blackout": 0, "refused": 0} for s in SIDES}
        self._out: dict[str, bytearray] = {s: bytearray() for s in SIDES}

    def feed(self, side: str, data: bytes, now: float) -> dict[str, bytes]:
        """Bytes the ``side`` driver wrote to its port at ``now``; return bytes for each side's port."""
        self._advance(now)
        self._take(side, self.emulators[side].feed(bytes(data), self.now))
        self._settle(self.now)
        return self._flush()

    def advance(self, now: float) -> dict[str, bytes]:
        """Run to ``now``; return bytes for each side's port."""
        self._advance(now)
        return self._flush()

    def next_deadline(self) -> float | None:
        return min((t for t in self._times() if t > self.now), default=None)

    # -- internals ------------------------------------------------------------

    def _times(self) -> list[float]:
        times = [
            self.link.up.next_deadline(),
            self.link.down.next_deadline(),
            *(e.next_deadline() for e in self.emulators.values()),
        ]
        times += [q[0] for q in self._leaving.values() if q]
        return [t for t in times if t is not None]

    def _advance(self, t: float) -> None:
        t = max(float(t), self.now)
        while True:
            self._settle(self.now)
            future = [x for x in self._times() if x > self.now]
            t_next = min(future, default=None)
            if t_next is None or t_next > t:
                break
            self.now = t_next
        self.now = t
        self._settle(t)

    def _take(self, side: str, out: EmulatorOutput) -> None:
        self._out[side] += out.to_port
        for frames in out.to_water:
            if frames:
                self._pending[side].append((self.now, list(frames)))

    def _settle(self, now: float) -> None:
        while True:
            for side, channel in self._rx.items():
                for t_arrive, frame in channel.poll(now):
                    self._take(side, self.emulators[side].from_water(frame, t_arrive))
            for side, emulator in self.emulators.items():
                while self._leaving[side] and self._leaving[side][0] <= now:
                    self._leaving[side].popleft()
                    self._take(side, emulator.transmitted(now))
                deadline = emulator.next_deadline()
                if deadline is not None and deadline <= now:
                    self._take(side, emulator.tick(now))
            started = False
            for side in sorted(SIDES, key=lambda s: (self._last_start[s], SIDES.index(s))):
                pending, channel = self._pending[side], self._tx[side]
                if not pending:
                    continue
                if channel.can_transmit(now):
                    handed_at, frames = pending.popleft()
                    self.stats[side]["deferred"] += now > handed_at
                    try:
                        channel.transmit(frames, now)
                    except ValueError as exc:  # too many or too large frames: the emulator let them through
                        self.stats[side]["refused"] += 1
                        log.warning("%s modem: transmission refused by the channel: %s", side, exc)
                        continue
                    cfg = channel.config
                    self._leaving[side].append(
                        now + cfg.overhead_s_per_transmission + cfg.airtime_s(sum(len(f) for f in frames))
                    )
                    self._last_start[side] = now
                    self.stats[side]["transmissions"] += 1
                    started = True
                elif channel.blackout_at(now) is not None:
                    pending.popleft()
                    self.stats[side]["lost_in_blackout"] += 1
                    started = True  # look again: the next one may be lost too
            if not started:
                return

    def _flush(self) -> dict[str, bytes]:
        out = {s: bytes(b) for s, b in self._out.items() if b}
        for b in self._out.values():
            b.clear()
        return out


class WaterShell:
    """A :class:`Water` on two real pty pairs, in wall time. See the module docstring.

    ``paths``: the device path of each side's modem (give it to ``corobot link --modem``).
    """

    def __init__(self, water: Water, clock: Any = None, *, max_backlog_bytes: int = 1 << 16) -> None:
        from corobot.shared.clock import MonotonicClock

        self.water = water
        self.clock = clock if clock is not None else MonotonicClock()
        self.max_backlog_bytes = max_backlog_bytes
        self._master: dict[str, int] = {}
        self._slave: dict[str, int] = {}
        self.paths: dict[str, str] = {}
        self._backlog = {s: bytearray() for s in SIDES}
        self.backlog_dropped = {s: 0 for s in SIDES}
        self.bytes_in = {s: 0 for s in SIDES}
        self.bytes_out = {s: 0 for s in SIDES}
        try:
            for side in SIDES:
                master, slave = os.openpty()
                self._master[side], self._slave[side] = master, slave
                tty.setraw(slave)  # no echo, no line discipline: the bytes are binary frames
                os.set_blocking(master, False)
                self.paths[side] = os.ttyname(slave)
        except BaseException:
            self.close()
            raise
        self._selector = selectors.DefaultSelector()
        for side, fd in self._master.items():
            self._selector.register(fd, selectors.EVENT_READ, side)

    def run(self, stop: threading.Event, *, poll_s: float = 0.1) -> None:
        """Move bytes and time until ``stop`` is set."""
        while not stop.is_set():
            self.step(poll_s)

    def step(self, poll_s: float = 0.1) -> None:
        """Wait for bytes from a driver or the next model event (at most ``poll_s``), then process."""
        deadline = self.water.next_deadline()
        wait = poll_s if deadline is None else min(poll_s, max(0.0, deadline - self.clock.now()))
        for key, events in self._selector.select(wait):
            side = key.data
            if events & selectors.EVENT_READ:
                try:
                    data = os.read(key.fd, 4096)
                except BlockingIOError:
                    data = b""
                except OSError as exc:  # EIO: no slave end open (cannot happen while we hold one)
                    if exc.errno != errno.EIO:
                        raise
                    data = b""
                if data:
                    self.bytes_in[side] += len(data)
                    self._queue(self.water.feed(side, data, self.clock.now()))
            if events & selectors.EVENT_WRITE:
                self._write(side)
        self._queue(self.water.advance(self.clock.now()))

    def inject(self, side: str, data: bytes) -> None:
        """Write raw bytes to ``side``'s device as if its modem had said them (fault tests: line noise)."""
        self._queue({side: bytes(data)})

    def _queue(self, out: dict[str, bytes]) -> None:
        for side, data in out.items():
            room = self.max_backlog_bytes - len(self._backlog[side])
            if len(data) > room:  # nobody reads this device: keep the oldest bytes, count the rest
                self.backlog_dropped[side] += len(data) - max(room, 0)
                data = data[: max(room, 0)]
            self._backlog[side] += data
            self._write(side)

    def _write(self, side: str) -> None:
        backlog = self._backlog[side]
        while backlog:
            try:
                n = os.write(self._master[side], backlog)
            except (BlockingIOError, InterruptedError):
                break
            self.bytes_out[side] += n
            del backlog[:n]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if backlog else 0)
        self._selector.modify(self._master[side], events, side)

    def stats(self) -> dict[str, Any]:
        return {
            side: {
                **self.water.stats[side],
                "bytes_from_driver": self.bytes_in[side],
                "bytes_to_driver": self.bytes_out[side],
                "backlog_dropped": self.backlog_dropped[side],
            }
            for side in SIDES
        }

    def close(self) -> None:
        selector = getattr(self, "_selector", None)
        if selector is not None:
            selector.close()
        for fd in (*self._master.values(), *self._slave.values()):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master.clear()
        self._slave.clear()


def build_water(
    driver: str, up: ChannelConfig, down: ChannelConfig, *, seed: int | None = None, start_s: float = 0.0
) -> Water:
    """A :class:`Water` with two ``driver`` emulators (ConfigError if there is no such emulator)."""
    from corobot.shared.errors import ConfigError
    from corobot.sim.modems import EMULATORS

    if driver not in EMULATORS:
        raise ConfigError("--driver", f"unknown modem {driver!r} (known: {', '.join(EMULATORS)})")
    emulators = {}
    for side in SIDES:
        tx, rx = (up, down) if side == VEHICLE else (down, up)
        try:
            emulators[side] = EMULATORS[driver](side=side, tx=tx, rx=rx)
        except ImportError as exc:
            raise ConfigError("--driver", f"the {driver} emulator is not available here ({exc})") from None
    return Water(emulators, up, down, seed=seed, start_s=start_s)


class SimulatedSplitLink:
    """Both halves of a split link and the emulated water between them, in one process, in simulated time.

    Two :class:`link.split_core.SplitCore` with their real drivers, two emulators and a :class:`Water`: the
    split link as it runs in the field minus the serial ports and Zenoh, driven by one discrete-event loop
    (for unit tests and benchmarks; :class:`link.simulator.LinkSimulator` is the relay's counterpart).
    ``on_delivery(t, delivery)`` may return ``[(side, key, payload), ...]`` to offer at ``t`` (a scripted
    reply); every :class:`~link.gateway.Delivery` is kept in :attr:`delivered` as ``(t, delivery)``.
    """

    def __init__(
        self,
        driver: str,
        up: ChannelConfig,
        down: ChannelConfig,
        *,
        mission_id: str = "demo",
        seed: int | None = None,
        start_s: float = 0.0,
        on_delivery=None,
        queues=None,
    ) -> None:
        from corobot.link.modems import DRIVERS
        from corobot.link.split_core import SplitCore

        self.water = build_water(driver, up, down, seed=seed, start_s=start_s)
        self.cores = {}
        for side in SIDES:
            tx, rx = (up, down) if side == VEHICLE else (down, up)
            self.cores[side] = SplitCore(
                side,
                DRIVERS[driver](side=side, tx=tx, rx=rx),
                up,
                down,
                queues,
                mission_id=mission_id,
                start_s=start_s,
                stats_period_s=None,
            )
        self.now = float(start_s)
        self.on_delivery = on_delivery
        self.delivered: list[tuple[float, Any]] = []
        self.outputs: dict[str, list] = {s: [] for s in SIDES}
        for side, core in self.cores.items():
            self._route(side, core.start(self.now))

    def offer(self, side: str, key: str, payload: bytes, now: float):
        self._to(now)
        result = self.cores[side].offer(key, payload, self.now)
        self._route(side, self.cores[side].advance(self.now))
        return result

    def run_until(self, t_end: float) -> None:
        while True:
            times = [self.water.next_deadline(), *(c.next_deadline() for c in self.cores.values())]
            t = min((x for x in times if x is not None), default=None)
            if t is None or t > t_end:
                break
            self._to(max(t, self.now))
        self._to(t_end)

    def _to(self, t: float) -> None:
        self.now = max(self.now, float(t))
        self._from_water(self.water.advance(self.now))
        for side, core in self.cores.items():
            self._route(side, core.advance(self.now))

    def _from_water(self, out: dict[str, bytes]) -> None:
        for side, data in out.items():
            self._route(side, self.cores[side].feed(data, self.now))

    def _route(self, side: str, outputs: list) -> None:
        from corobot.link.split_core import Delivery, PortWrite

        for o in outputs:
            self.outputs[side].append(o)
            if isinstance(o, PortWrite):
                self._from_water(self.water.feed(side, o.data, self.now))
            elif isinstance(o, Delivery):
                self.delivered.append((self.now, o))
                for reply_side, key, payload in self.on_delivery(self.now, o) if self.on_delivery else ():
                    self.cores[reply_side].offer(key, payload, self.now)
                    self._route(reply_side, self.cores[reply_side].advance(self.now))


# -- corobot modem-water ---------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from corobot.link.presets import PRESETS
    from corobot.shared.logs import add_log_level_argument
    from corobot.sim.modems import EMULATORS

    parser.description = (
        "Emulate two modems joined by water, for rehearsing the split link without hardware. Makes two "
        "serial devices (pseudo-terminals), one per side, prints their paths, and carries what one side's "
        "driver sends to the other, shaped like the channel preset (bit rate, frames, delay, loss, half "
        "duplex). Example: corobot modem-water --driver transparent --preset whoi-fsk0, then corobot link "
        "--side vehicle --modem serial:<vehicle path> --driver transparent ... and its topside twin."
    )
    parser.add_argument(
        "--driver",
        default="transparent",
        choices=sorted(EMULATORS),
        help="which modem to emulate (the driver corobot link --driver will use)",
    )
    parser.add_argument("--preset", default="whoi-fsk0", choices=sorted(PRESETS), help="channel preset")
    parser.add_argument("--seed", type=int, default=None, help="loss seed (the relay's --seed gives the same losses)")
    parser.add_argument(
        "--loss",
        type=float,
        default=None,
        metavar="P",
        help="probability each frame is lost, both directions (default: the preset's, 0)",
    )
    parser.add_argument(
        "--range-m", type=float, default=None, metavar="M", help="acoustic range, m (one-way delay = range / 1500 m/s)"
    )
    parser.add_argument(
        "--exit-after-s",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: run until SIGINT/SIGTERM)",
    )
    add_log_level_argument(parser)


def run(args: argparse.Namespace) -> int:
    from corobot.link.presets import preset
    from corobot.shared.lifecycle import stop_on_signals
    from corobot.shared.logs import setup_logging

    setup_logging(args.log_level)
    overrides = {k: v for k, v in (("loss_probability", args.loss), ("range_m", args.range_m)) if v is not None}
    up, down = preset(args.preset, **overrides)
    shell = WaterShell(build_water(args.driver, up, down, seed=args.seed))
    try:
        print(f"vehicle modem: {shell.paths[VEHICLE]}", flush=True)
        print(f"topside modem: {shell.paths[TOPSIDE]}", flush=True)
        with stop_on_signals() as stop:
            if args.exit_after_s is not None:
                timer = threading.Timer(args.exit_after_s, stop.set)
                timer.daemon = True
                timer.start()
            shell.run(stop)
    finally:
        shell.close()
    for side, st in shell.stats().items():
        log.info("%s modem: %s", side, ", ".join(f"{k} {v}" for k, v in st.items()))
    return 0


if __name__ == "__main__":  # python -m sim.modems.water
    from corobot.cli import main as _corobot_main

    sys.exit(_corobot_main(["modem-water", *sys.argv[1:]]))
