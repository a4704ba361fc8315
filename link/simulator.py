"""Two link endpoints joined by a shaped channel, run in simulated time.

Theory of operation
-------------------
:class:`LinkSimulator` is the whole link in one object: a vehicle-side and a
topside :class:`~link.endpoint.Endpoint` and a :class:`~link.channel.Link`
(``up`` vehicle -> topside, ``down`` topside -> vehicle). It is a
discrete-event loop, sans-IO like its parts: the caller pushes payloads at a
side and advances time; frames move from a side's endpoint onto its channel
whenever the channel is free, and from the channel into the other endpoint
when they arrive. The experiment runner drives it in simulated time
(:mod:`sim.study.link_channel`); the relay process drives the same object in wall
time (:mod:`link.relay_core`), so both modes shape traffic identically.

Invariants: time never goes back (``ValueError``); given the seed and what is
pushed when, everything it delivers, and when, is determined.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import numpy as np

from corobot.link.channel import ChannelConfig, Link
from corobot.link.endpoint import Delivered, Endpoint, Event, NothingToSend
from corobot.link.presets import DEFAULT_QUEUES
from corobot.link.queues import QueueConfig

VEHICLE = "vehicle"
TOPSIDE = "topside"
SIDES = (VEHICLE, TOPSIDE)


def transmission_hold_s(cfg: ChannelConfig) -> float:
    """How long one full transmission holds its transmitter: to its last bit's arrival on a half-duplex
    medium (no one else may speak until then), to its last bit's departure otherwise. Paces the endpoint's
    ``link_share`` classes (:mod:`link.queues`)."""
    if cfg.half_duplex:
        return cfg.full_transmission_s()
    return cfg.overhead_s_per_transmission + cfg.airtime_s(cfg.packet_bytes)


def round_trip_s(up: ChannelConfig, down: ChannelConfig) -> float:
    """One full transmission each way, start to last delivery, in seconds."""
    return up.full_transmission_s() + down.full_transmission_s()


class LinkSimulator:
    """Two :class:`Endpoint` objects joined by a :class:`~link.channel.Link`, in simulated time.

    ``up`` is the vehicle -> topside channel, ``down`` topside -> vehicle.
    Deterministic: the loss patterns depend only on ``seed`` (or, if it is
    None, on the configs' own seeds) and on what is pushed when.

    A discrete-event loop: at each instant it (1) hands frames that arrive to
    the receiving endpoint, (2) runs the endpoints' timers, (3) starts a
    transmission on every channel that is free and whose endpoint has
    something to send. On a half-duplex medium both sides become free at the
    same instant; the side that transmitted less recently goes first.

    Typical use from an experiment runner::

        sim = LinkSimulator(up, down, DEFAULT_QUEUES, seed=7)
        sim.push("vehicle", "label_request", thumbnail, now=t)
        while (t_next := sim.next_deadline()) is not None and t_next <= horizon:
            for t_arrive, side, msg in sim.run_until(t_next):
                ...  # e.g. at topside: sim.push("topside", "label", label, now=t_arrive)

    ``push`` and ``run_until`` never go back in time (``ValueError``).
    Retry timeouts not set per class default to ``2 * round_trip_s(up, down)``
    (the peer may have one transmission of its own queued before the ack).
    """

    def __init__(
        self,
        up: ChannelConfig,
        down: ChannelConfig,
        queues: Mapping[str, QueueConfig] | None = None,
        *,
        seed: int | None = None,
        retry_timeout_s: float | None = None,
        vehicle_node_id: int = 1,
        topside_node_id: int = 0,
        start_s: float = 0.0,
        **endpoint_options,
    ) -> None:
        if queues is None:
            queues = DEFAULT_QUEUES
        up.validate()
        down.validate()
        if seed is not None:
            up_seq, down_seq = np.random.SeedSequence(seed).spawn(2)
            up = dataclasses.replace(up, seed=int(up_seq.generate_state(1)[0]))
            down = dataclasses.replace(down, seed=int(down_seq.generate_state(1)[0]))
        self.link = Link(up, down)
        if retry_timeout_s is None:
            retry_timeout_s = 2.0 * round_trip_s(up, down)
        self.retry_timeout_s = retry_timeout_s
        self.endpoints = {
            VEHICLE: Endpoint(
                queues,
                frame_bytes=up.frame_bytes,
                frames_per_transmission=up.frames_per_transmission,
                node_id=vehicle_node_id,
                default_retry_timeout_s=retry_timeout_s,
                transmission_s=transmission_hold_s(up),
                **endpoint_options,
            ),
            TOPSIDE: Endpoint(
                queues,
                frame_bytes=down.frame_bytes,
                frames_per_transmission=down.frames_per_transmission,
                node_id=topside_node_id,
                default_retry_timeout_s=retry_timeout_s,
                transmission_s=transmission_hold_s(down),
                **endpoint_options,
            ),
        }
        self._tx = {VEHICLE: self.link.up, TOPSIDE: self.link.down}
        self._rx = {TOPSIDE: self.link.up, VEHICLE: self.link.down}
        self._last_start = {VEHICLE: -math.inf, TOPSIDE: -math.inf}
        self.now = float(start_s)
        self._deliveries: list[tuple[float, str, Delivered]] = []
        self._events: list[tuple[float, str, Event]] = []

    def push(self, side: str, msg_class: str, payload: bytes, now: float | None = None) -> int:
        """Queue a message at ``side`` at time ``now`` (default: the current sim time); return its id.

        Deliveries that happen up to ``now`` are kept for the next :meth:`run_until`.
        """
        endpoint = self._endpoint(side)
        now = self.now if now is None else float(now)
        self._advance(now)
        msg_id = endpoint.push(msg_class, payload, now)
        self._settle(now)
        return msg_id

    def run_until(self, t: float) -> list[tuple[float, str, Delivered]]:
        """Advance to ``t``; return ``[(delivery_time_s, receiving_side, Delivered), ...]`` in time order."""
        self._advance(float(t))
        out, self._deliveries = self._deliveries, []
        return out

    def next_deadline(self) -> float | None:
        """The next time anything happens (delivery, transmitter frees, timer), or None if idle."""
        times = [
            self.link.up.next_deadline(),
            self.link.down.next_deadline(),
            *(e.next_deadline() for e in self.endpoints.values()),
        ]
        future = [t for t in times if t is not None and t > self.now]
        if self._deliveries:
            future.append(self.now)
        return min(future, default=None)

    def events(self) -> list[tuple[float, str, Event]]:
        """Sender-side events (:class:`Acked`, :class:`Expired`) since the last call: ``(time_s, side, event)``."""
        out, self._events = self._events, []
        return out

    def endpoint(self, side: str) -> Endpoint:
        return self._endpoint(side)

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters of both endpoints and both channels, for telemetry and benchmarks."""
        return {
            VEHICLE: self.endpoints[VEHICLE].stats.as_dict(),
            TOPSIDE: self.endpoints[TOPSIDE].stats.as_dict(),
            "up": dataclasses.asdict(self.link.up.stats),
            "down": dataclasses.asdict(self.link.down.stats),
        }

    # -- loop -----------------------------------------------------------------

    def _endpoint(self, side: str) -> Endpoint:
        try:
            return self.endpoints[side]
        except KeyError:
            raise ValueError(f"unknown side {side!r} (known: {', '.join(SIDES)})") from None

    def _advance(self, t: float) -> None:
        if t < self.now:
            raise ValueError(f"cannot go back in time: now={self.now!r}, asked for {t!r}")
        while True:
            self._settle(self.now)
            times = [
                self.link.up.next_deadline(),
                self.link.down.next_deadline(),
                *(e.next_deadline() for e in self.endpoints.values()),
            ]
            future = [x for x in times if x is not None and x > self.now]
            t_next = min(future, default=None)
            if t_next is None or t_next > t:
                break
            self.now = t_next
        self.now = t
        self._settle(t)

    def _settle(self, now: float) -> None:
        while True:
            for side, channel in self._rx.items():
                endpoint = self.endpoints[side]
                for t_arrive, frame in channel.poll(now):
                    for msg in endpoint.receive(frame, t_arrive):
                        self._deliveries.append((t_arrive, side, msg))
            for side, endpoint in self.endpoints.items():
                for event in endpoint.poll(now):
                    self._events.append((event.at_s, side, event))
            started = False
            for side in sorted(SIDES, key=lambda s: (self._last_start[s], SIDES.index(s))):
                channel = self._tx[side]
                if not channel.can_transmit(now):
                    continue
                frames = self.endpoints[side].next_transmission(now)
                if not isinstance(frames, NothingToSend):
                    channel.transmit(frames, now)
                    self._last_start[side] = now
                    started = True
            if not started:
                return
