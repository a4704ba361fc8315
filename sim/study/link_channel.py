"""The "link" labelling mode: label delays come from the real link code, in simulated time.

Theory of operation: instead of the paper's fixed labelling period, each label
request becomes the real bytes the vehicle process would send -- a
:class:`shared.messages.LabelRequest` carrying a JPEG thumbnail of the camera
tile, encoded by :mod:`shared.codec` -- and is pushed into the same
:class:`link.simulator.LinkSimulator` (queues, fragmentation, acks, channel
timing and loss) that the relay process runs in real time. When it reaches
topside the operator answers at once -- the oracle (R(x) at the cell; the
default), or with ``operator=`` a :class:`sim.study.operator.ImageJudgeOperator`,
which judges the thumbnail bytes that crossed the link; the vehicle then sends
the thumbnail ``vehicle/node.py`` sends (:func:`vehicle.thumbnail.fit_best_thumbnail`),
while the oracle's requests keep the legacy JPEG so the paper reproduction's link
timing stays bit for bit. The encoded
:class:`shared.messages.Label` goes back down the link. A request the link
gives up on (TTL, overflow) is *released*: the executive may ask again.

The link is not left to labels alone: the processes' background traffic --
vehicle telemetry and heartbeats, topside heartbeats, and the application
acknowledgements of every request and label -- is pushed too, at the periods
the processes use by default (:class:`BackgroundTraffic`), so that on a
half-duplex acoustic link the labels queue behind it as they do in a rehearsal.

Time: the runner counts steps; the link counts seconds. ``step_s`` converts
(mission seconds per one-cell step). A label that arrives at time t is applied
at step ceil(t / step_s), the first step that starts after it arrived.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from corobot.link.endpoint import Delivered, Expired
from corobot.link.presets import preset
from corobot.link.simulator import TOPSIDE, VEHICLE, LinkSimulator
from corobot.shared.codec import decode, encode
from corobot.shared.messages import Heartbeat, Label, LabelRequest, MissionState, Telemetry, ack_for
from corobot.vehicle.executive import LabelEvent, QueryRequest
from corobot.vehicle.node import label_request_message
from corobot.vehicle.thumbnail import encode_thumbnail


@dataclass(frozen=True, slots=True, kw_only=True)
class BackgroundTraffic:
    """Periods (mission seconds) of the messages that share the link with labels; None: not sent.

    Defaults are the processes' defaults (vehicle/node.py, topside/config.py).
    """

    vehicle_telemetry_s: float | None = 10.0
    vehicle_heartbeat_s: float | None = 5.0
    topside_heartbeat_s: float | None = 1.0
    acks: bool = True  # topside acks each request, the vehicle acks each label


class LinkChannel:
    """Label channel over the simulated link; the operator is the oracle (interest map) or ``operator``."""

    def __init__(
        self,
        preset_name: str,
        *,
        interest: np.ndarray,
        camera,
        step_s: float = 1.0,
        thumbnail_bytes: int = 300,
        seed: int = 0,
        mission_id: str = "sim",
        cell_size_m: float = 1.0,
        background: BackgroundTraffic = BackgroundTraffic(),
        operator=None,
        **overrides,
    ) -> None:
        from corobot.link.relay_core import relay_wire_options

        up, down = preset(preset_name, **overrides)
        self.sim = LinkSimulator(up, down, seed=seed, **relay_wire_options(mission_id))  # the relay's wire format
        self.interest = interest
        self.camera = camera
        self.operator = operator
        self.step_s = float(step_s)
        self.thumbnail_bytes = thumbnail_bytes
        self.mission_id = mission_id
        self.cell_size_m = cell_size_m
        self._request_of_wire_id: dict[int, int] = {}
        self._labels: list[LabelEvent] = []
        self._released: list[int] = []
        self.bytes_up = 0
        self.bytes_down = 0
        self.background = background
        periodic = {
            "vehicle_telemetry": (VEHICLE, "telemetry", background.vehicle_telemetry_s),
            "vehicle_heartbeat": (VEHICLE, "heartbeat", background.vehicle_heartbeat_s),
            "topside_heartbeat": (TOPSIDE, "heartbeat", background.topside_heartbeat_s),
        }
        # name -> (side, message class, period in seconds), for the streams that run (a period, not None or 0)
        self._periodic: dict[str, tuple[str, str, float]] = {
            name: (side, cls, period) for name, (side, cls, period) in periodic.items() if period
        }
        self._next_push = {name: 0.0 for name in self._periodic}
        self._seq = 0

    def send(self, request: QueryRequest, now_steps: float) -> None:
        t = now_steps * self.step_s
        self._advance(t)
        if self.operator is None:
            jpeg = encode_thumbnail(self.camera.render(*request.cell), max_bytes=self.thumbnail_bytes)
        else:
            jpeg = self.operator.thumbnail(request.cell)
        msg = label_request_message(request, jpeg, mission_id=self.mission_id, cell_size_m=self.cell_size_m, stamp_s=t)
        payload = encode(msg)
        self.bytes_up += len(payload)
        wire_id = self.sim.push(VEHICLE, "label_request", payload, now=t)
        self._request_of_wire_id[wire_id] = request.image_id

    def poll(self, now_steps: float) -> tuple[tuple[LabelEvent, ...], tuple[int, ...]]:
        """(labels that arrived by now, requests released since the last poll)."""
        self._advance(now_steps * self.step_s)
        labels, released = tuple(self._labels), tuple(self._released)
        self._labels, self._released = [], []
        return labels, released

    def _advance(self, t: float) -> None:
        """Run the link to time ``t``, pushing background traffic at its own times on the way."""
        while True:
            t_link = self.sim.next_deadline()
            name = min(self._next_push, key=self._next_push.__getitem__, default=None)
            t_push = self._next_push[name] if name else math.inf
            t_next = min(t_link if t_link is not None else math.inf, t_push)
            if t_next > t:
                break
            for t_arrive, side, delivered in self.sim.run_until(t_next):
                self._deliver(t_arrive, side, delivered)
            self._collect_events()
            if name and t_push <= t_next:
                self._push_background(name, t_push)
        for t_arrive, side, delivered in self.sim.run_until(t):
            self._deliver(t_arrive, side, delivered)
        self._collect_events()

    def _push_background(self, name: str, now: float) -> None:
        side, msg_class, period = self._periodic[name]
        self._seq += 1
        msg: Telemetry | Heartbeat
        if msg_class == "telemetry":
            msg = Telemetry(
                mission_id=self.mission_id,
                stamp_s=now,
                north_m=0.0,
                east_m=0.0,
                depth_m=0.0,
                heading_rad=0.0,
                mission_step=int(now / self.step_s),
                reward_collected=0,
                reward_estimated=0.0,
                labels_known=0,
                queries_pending=1,
                queue_depth=0,
                state=MissionState.RUNNING,
                autopilot_ok=True,
            )
        else:
            msg = Heartbeat(mission_id=self.mission_id, node=side, stamp_s=now, seq=self._seq)
        self.sim.push(side, msg_class, encode(msg), now=now)
        self._next_push[name] = now + period

    def _deliver(self, t_arrive: float, side: str, delivered: Delivered) -> None:
        msg = decode(delivered.payload)
        if side == TOPSIDE and isinstance(msg, LabelRequest):
            if self.background.acks:
                self.sim.push(TOPSIDE, "ack", encode(ack_for(msg, stamp_s=t_arrive)), now=t_arrive)
            if self.operator is None:
                interesting, who = bool(self.interest[msg.cell_ix, msg.cell_iy]), "oracle"
            else:
                interesting, who = self.operator.judge_bytes(msg.jpeg), self.operator.name
            label = Label(
                mission_id=msg.mission_id,
                image_id=msg.image_id,
                interesting=interesting,
                operator=who,
                stamp_s=t_arrive,
            )
            payload = encode(label)
            self.bytes_down += len(payload)
            self.sim.push(TOPSIDE, "label", payload, now=t_arrive)
        elif side == VEHICLE and isinstance(msg, Label):
            if self.background.acks:
                self.sim.push(VEHICLE, "ack", encode(ack_for(msg, stamp_s=t_arrive)), now=t_arrive)
            # applied at the first step that starts at or after its arrival
            self._labels.append(
                LabelEvent(
                    image_id=msg.image_id, interesting=msg.interesting, stamp_s=math.ceil(t_arrive / self.step_s - 1e-9)
                )
            )

    def _collect_events(self) -> None:
        for _, side, event in self.sim.events():
            if side == VEHICLE and isinstance(event, Expired) and event.msg_class == "label_request":
                image_id = self._request_of_wire_id.pop(event.msg_id, None)
                if image_id is not None:
                    self._released.append(image_id)


@functools.lru_cache(maxsize=64)
def nominal_period_steps(preset_name: str, *, step_s: float = 1.0, thumbnail_bytes: int = 300, **overrides) -> float:
    """Steps from a request to its label on an idle, loss-free link (no background traffic)."""
    from corobot.sim.world.camera import Camera
    from corobot.sim.world.maps import TopicMap

    z = np.full((4, 4, 2), 0.5)
    channel = LinkChannel(
        preset_name,
        interest=np.zeros((4, 4), bool),
        camera=Camera(TopicMap(z)),
        step_s=step_s,
        thumbnail_bytes=thumbnail_bytes,
        background=BackgroundTraffic(
            vehicle_telemetry_s=None, vehicle_heartbeat_s=None, topside_heartbeat_s=None, acks=False
        ),
        **{**overrides, "loss_probability": 0.0},
    )
    channel.send(
        QueryRequest(image_id=0, stamp_s=0, cell=(1, 1), z=z[1, 1], selector="uniform", utility=0.0, n_candidates=1),
        0.0,
    )
    for step in range(1, 100_000):
        labels, _ = channel.poll(step)
        if labels:
            return float(step)
    raise ValueError(f"preset {preset_name!r}: no label came back within 100000 steps")
