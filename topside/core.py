"""The topside station's sans-IO core: label requests in, an operator's verdicts out, nothing lost.

Theory of operation
-------------------
:class:`StationCore` is the sans-IO heart. It is handed received payloads
(``handle(key, payload, now)``) and ticked (``step(now)``); it never reads a
clock, never sleeps and publishes only through the ``publish(msg)`` function
it was given. It owns the :class:`~topside.store.Store` (the data directory)
and the operator backend (``topside.operators``).

* **LabelRequest** -> if its ``image_id`` is new: image + metadata written
  (fsynced), handed to the operator. New or duplicate, an ``Ack`` is published
  (the vehicle resends until it hears one, so a lost Ack must be re-earned).
* **operator answer** -> ``Label(operator=<backend name>, stamp_s=now)``
  appended to ``labels.jsonl`` and fsynced, *then* published. The first answer
  for an image wins; later ones are counted and dropped.
* **Ack of a Label** (acked_type ``"Label"``, acked_id = image_id) -> recorded
  in ``acks.jsonl``; that label is no longer resent. Unacknowledged labels are
  resent after ``label_resend_s``, then 2x, 4x ... that, capped at
  ``label_resend_max_s`` (mission seconds).
* Every message from the vehicle is also shown to an operator backend that
  has ``observe(message, now)`` (the web console's map, state and link status).
* **Telemetry / MissionStatus** -> ``telemetry.jsonl``; a MissionStatus saying
  done or aborted is acknowledged (``Ack(acked_type="MissionStatus", acked_id=step)``),
  each copy, since the vehicle repeats its final status until it hears one. **Heartbeat** -> noted
  (the status line says when the vehicle was last heard); a vehicle heartbeat
  count that starts again (a restarted vehicle), or a heartbeat after a silence
  of half ``label_resend_s``, makes every unacknowledged label due at once.
* **Refinement** (a layer of "more detail" the operator asked for with
  :meth:`StationCore.request_detail`, or a backend's ``detail_wanted()``) ->
  applied only on top of exactly the layers before it (layer n needs layers
  1..n-1 of the same image) and only if it composes
  (:func:`shared.imagelayers.compose`) to the size it declares: then its bytes,
  the refined view and a line in ``refinements.jsonl`` are written (fsynced)
  and the operator is shown it; a duplicate is counted, anything else is a
  counted drop (``refinements_dropped``) that changes nothing.
* Bytes that do not decode, decode to a type the key does not carry, or name
  another mission are counted as malformed, logged at most once per
  ``log_every_s`` and dropped.
* Every ``heartbeat_period_s`` a ``Heartbeat(node="topside")``; every
  ``status_period_s`` a one-line status in the log; scripted commands
  (``command_at``) are published at their mission time and resent every
  ``command_resend_s`` until acked (at most ``command_max_attempts`` sends).

Restart: ``StationCore.__init__`` loads the data directory. Requests without a
label are asked again; labels without an ack are resent on the first step;
scripted commands already on record in ``commands.jsonl`` are not sent again.

The Zenoh shell around it is :mod:`topside.station`.
"""

from __future__ import annotations

import dataclasses
import logging
import secrets
from dataclasses import dataclass
from typing import Any, Callable

from corobot.shared import topics
from corobot.shared.codec import decode
from corobot.shared.errors import DecodeError
from corobot.shared.imagelayers import MAX_LAYERS, compose
from corobot.shared.messages import (
    Ack,
    DetailRequest,
    Heartbeat,
    Label,
    LabelRequest,
    Message,
    MissionState,
    MissionStatus,
    OperatorCommand,
    Refinement,
    Telemetry,
    ack_for,
)
from corobot.shared.ratelog import RateGate
from corobot.topside.config import ScheduledCommand, StationConfig
from corobot.topside.operators import Operator, OperatorError
from corobot.topside.store import PLACEHOLDER_JPEG, Store, message_record, request_from_record, utc_now

__all__ = ["Counters", "StationCore"]

log = logging.getLogger("topside")

#: The vehicle's final states: their MissionStatus is acknowledged (the vehicle repeats it until then).
_FINAL_STATES = (MissionState.DONE, MissionState.ABORTED)
#: Message types that may arrive on topside/in, by the kind of key they arrive on.
_ACCEPTED: dict[str, type[Message]] = {  # keyed by str: a parsed key's kind is a str (Kind is a StrEnum)
    topics.LABEL_REQUEST: LabelRequest,
    topics.TELEMETRY: Telemetry,
    topics.STATUS: MissionStatus,
    topics.HEARTBEAT: Heartbeat,
    topics.ACK: Ack,
    topics.REFINEMENT: Refinement,
}


@dataclass
class Counters:
    requests: int = 0  # distinct LabelRequests stored
    duplicate_requests: int = 0
    labels_sent: int = 0  # distinct labels decided and published
    resends: int = 0  # label re-publications
    acks: int = 0  # Acks received (any type)
    labels_acked: int = 0
    malformed: int = 0  # undecodable / wrong key / other mission
    telemetry: int = 0  # Telemetry + MissionStatus logged
    heartbeats_rx: int = 0
    operator_errors: int = 0
    late_answers: int = 0  # answers for images already labelled / unknown
    commands_sent: int = 0  # scripted command publications (incl. resends)
    detail_requests: int = 0  # DetailRequests published ("more detail")
    refinements: int = 0  # refinement layers applied
    duplicate_refinements: int = 0
    refinements_dropped: int = 0  # unknown image, out of order, or not composing to what it declares

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


@dataclass
class _Outstanding:
    """A Label waiting for the vehicle's Ack."""

    label: Label
    next_s: float
    interval_s: float
    sends: int = 1
    #: last sent before anything was heard from the vehicle since this start: perhaps into a link that
    #: was not up yet (the relay restarting with us), so it is sent again on the vehicle's first heartbeat
    blind: bool = False


@dataclass
class _PendingCommand:
    index: int
    scheduled: ScheduledCommand
    message: OperatorCommand | None = None
    next_s: float = 0.0
    sends: int = 0
    acked: bool = False


class StationCore:
    """Sans-IO station. ``publish(msg)`` is called for every outgoing message, in order."""

    def __init__(
        self,
        config: StationConfig,
        store: Store,
        operator: Operator,
        publish: Callable[[Message], None],
        *,
        now: float = 0.0,
    ) -> None:
        self.config = config
        self.store = store
        self.operator = operator
        self.publish = publish
        self.counters = Counters()
        self.requests: dict[int, dict[str, Any]] = {}
        self.labels: dict[int, Label] = {}
        self.acked: set[int] = set()
        self._outstanding: dict[int, _Outstanding] = {}
        self._asked: set[int] = set()
        self._hb_seq = 0
        self._next_hb_s = now
        self._next_status_s = now + config.status_period_s
        self._last_vehicle_s: float | None = None
        self._vehicle_hb_seq: int | None = None  # the vehicle's last heartbeat count (a restart starts it again)
        self._last_state: str | None = None
        self._warn_gate = RateGate(self.config.log_every_s)
        self._commands: list[_PendingCommand] = []
        self.layers: dict[int, list[bytes]] = {}  # image id -> refinement layers applied, in order
        self.layer_bytes: dict[int, int] = {}  # image id -> bytes received of it (thumbnail + layers)
        self._reload(now)

    # -- restart ---------------------------------------------------------

    def _reload(self, now: float) -> None:
        loaded = self.store.open()
        self.requests = dict(loaded.requests)
        self.acked = set(loaded.acked_labels)
        for iid, rec in loaded.labels.items():
            try:
                label = Label(
                    mission_id=self.config.mission,
                    image_id=iid,
                    interesting=rec["interesting"],
                    operator=rec.get("operator") or self.operator.name,
                    stamp_s=max(0.0, float(rec.get("stamp_s", 0.0))),
                )
            except (ValueError, TypeError, KeyError) as exc:
                log.warning("labels.jsonl: skipping unusable record for image %s (%s)", iid, exc)
                continue
            self.labels[iid] = label
            if iid not in self.acked:
                # due on the first step: the vehicle may have missed it while we were down
                self._outstanding[iid] = _Outstanding(label, next_s=now, interval_s=self.config.label_resend_s, sends=1)
        for iid, recs in loaded.refinements.items():
            layers = []
            for rec in recs:
                data = self.store.read_layer(iid, rec["layer"])
                if data is None:
                    log.warning("image %d: refinement layer %d missing; later layers not restored", iid, rec["layer"])
                    break
                layers.append(data)
            if layers:
                self.layers[iid] = layers
        # ids are ints when we wrote them; anything else (a hand-edited line: a list is unhashable) matches nothing
        sent = {rec["script_index"]: rec for rec in loaded.commands if isinstance(rec.get("script_index"), int)}
        acked_cmds = {
            rec["acked_id"]
            for rec in loaded.acks
            if rec.get("acked_type") == "OperatorCommand" and isinstance(rec.get("acked_id"), int)
        }
        for i, sc in enumerate(self.config.scheduled_commands()):
            pc = _PendingCommand(i, sc)
            prior = sent.get(i)  # how it was sent before a restart, if it was
            if prior is not None and prior.get("scheduled") == sc.spec():
                # sent before the restart: same command_id (the vehicle de-duplicates), resend only if unacked
                try:
                    pc.message = OperatorCommand(
                        mission_id=self.config.mission,
                        command_id=prior["command_id"],
                        stamp_s=max(0.0, float(prior.get("stamp_s", 0.0))),
                        command=sc.command,
                        selector=sc.selector,
                    )
                    pc.acked = prior["command_id"] in acked_cmds
                    pc.sends = 1
                    pc.next_s = now
                except (ValueError, TypeError, KeyError):
                    pc.message = None
            self._commands.append(pc)
        if loaded.requests or loaded.labels:
            log.info(
                "reloaded %s: %d requests, %d labels (%d unacknowledged), %d acks%s",
                self.store.data_dir,
                len(self.requests),
                len(self.labels),
                len(self._outstanding),
                len(loaded.acks),
                f"; {loaded.torn_lines} torn and {loaded.bad_lines} bad lines dropped"
                if loaded.torn_lines or loaded.bad_lines
                else "",
            )
        for iid in sorted(self.requests):
            if iid in self.labels:
                continue
            rec = self.requests[iid]
            jpeg = self.store.read_image(iid)
            if jpeg is None:
                log.warning("image %d: %s missing; asking the operator without it", iid, rec.get("jpeg_path"))
                jpeg = PLACEHOLDER_JPEG
            try:
                request = request_from_record(rec, jpeg)
            except (ValueError, TypeError) as exc:
                log.warning("requests.jsonl: cannot rebuild the request for image %d (%s); not re-asked", iid, exc)
                continue
            self._ask(request, now)

    # -- inputs ----------------------------------------------------------

    def _malformed(self, now: float, key: str, why: str) -> None:
        self.counters.malformed += 1
        held = self._warn_gate.admit("malformed", now)
        if held is not None:
            more = f" ({held} more since the last warning)" if held else ""
            log.warning("dropped a malformed payload on %s: %s%s", key, why, more)

    def handle(self, key: str, payload: Any, now: float) -> None:
        """One payload received on ``key`` at mission time ``now``. Never raises for bad input."""
        try:
            parsed = topics.parse(key)
        except ValueError as exc:
            self._malformed(now, key, str(exc))
            return
        expected = (
            _ACCEPTED.get(parsed.kind) if parsed.side == topics.TOPSIDE and parsed.direction == topics.IN else None
        )
        if expected is None or parsed.mission_id != self.config.mission:
            self._malformed(now, key, "not a topside/in key of this mission")
            return
        try:
            msg = decode(payload, expect=expected)
        except DecodeError as exc:
            self._malformed(now, key, str(exc))
            return
        if msg.mission_id != self.config.mission:
            self._malformed(
                now, key, f"message for mission {msg.mission_id!r}, this station is {self.config.mission!r}"
            )
            return
        self.handle_message(msg, now)

    def handle_message(self, msg: Message, now: float) -> None:
        if isinstance(msg, Refinement):  # shown to the operator only once it is known to apply
            self._on_refinement(msg, now)
            return
        self._show_operator(msg, now)
        if isinstance(msg, LabelRequest):
            self._on_request(msg, now)
        elif isinstance(msg, Ack):
            self._on_ack(msg, now)
        elif isinstance(msg, (Telemetry, MissionStatus)):
            self._last_vehicle_s = now
            self.counters.telemetry += 1
            self.store.save_telemetry(message_record(msg, received_s=now, received_utc=utc_now()))
            if isinstance(msg, MissionStatus) and msg.state.value != self._last_state:
                log.info(
                    "vehicle mission %s at step %d%s",
                    msg.state.value,
                    msg.step,
                    f": {msg.detail}" if msg.detail else "",
                )
                self._last_state = msg.state.value
            if isinstance(msg, MissionStatus) and msg.state in _FINAL_STATES:
                # the vehicle repeats its final status until this arrives (then it may exit); every copy is
                # acknowledged, since an Ack can be lost as well
                self.publish(ack_for(msg, stamp_s=now))
        elif isinstance(msg, Heartbeat):
            silent_s = None if self._last_vehicle_s is None else now - self._last_vehicle_s
            self._last_vehicle_s = now
            self.counters.heartbeats_rx += 1
            self._on_vehicle_heartbeat(msg, silent_s, now)

    def _show_operator(self, msg: Message, now: float) -> None:
        """Hand what the vehicle said to a backend that shows the mission (``observe``: the web console)."""
        observe = getattr(self.operator, "observe", None)
        if not callable(observe):
            return  # bots and the terminal prompt only answer questions
        try:
            observe(msg, now)
        except Exception as exc:  # noqa: BLE001 - a display fault must never cost a label or an ack
            self.counters.operator_errors += 1
            log.error("operator %s could not show a %s: %s", self.operator.name, type(msg).__name__, exc)

    def _on_vehicle_heartbeat(self, hb: Heartbeat, silent_s: float | None, now: float) -> None:
        """Resend every unacknowledged label now, not after a backoff that can outlast the mission, when the
        vehicle restarted (its heartbeat count starts again: it lost the labels it had received but not yet
        applied) or is heard again after a silence of half ``label_resend_s`` or more (it, or the relay, was
        down or the link blacked out: resends may have gone nowhere). The link never reorders heartbeats (it
        queues one at most, newest first) and a replayed one is refused before the core sees it."""
        last, self._vehicle_hb_seq = self._vehicle_hb_seq, hb.seq
        restarted = last is not None and hb.seq < last
        silent = silent_s is not None and silent_s >= self.config.label_resend_s / 2
        blind = [out for out in self._outstanding.values() if out.blind]
        if restarted or silent:
            due = list(self._outstanding.values())
            why = f"restarted (heartbeat {hb.seq} after {last})" if restarted else f"is back after {silent_s:.0f} s"
        elif blind:  # first heard since we (re)started: what we sent before may have gone nowhere
            due, why = blind, "is heard for the first time since this station started"
        else:
            return
        if not due:
            return
        log.info("the vehicle %s: resending %d unacknowledged labels now", why, len(due))
        for out in due:
            out.next_s = min(out.next_s, now)
            out.blind = False

    def _on_request(self, req: LabelRequest, now: float) -> None:
        self._last_vehicle_s = now
        if req.image_id in self.requests:
            self.counters.duplicate_requests += 1
        else:
            self.requests[req.image_id] = self.store.save_request(req, now)
            self.counters.requests += 1
            log.info(
                "label request: image %d at cell (%d, %d), selector %s",
                req.image_id,
                req.cell_ix,
                req.cell_iy,
                req.selector,
            )
        self.publish(ack_for(req, stamp_s=now))
        if req.image_id not in self.labels:
            self._ask(req, now)

    def _on_refinement(self, msg: Refinement, now: float) -> None:
        self._last_vehicle_s = now
        iid = msg.image_id
        have = self.layers.get(iid, [])
        if iid in self.requests and msg.layer <= len(have):
            self.counters.duplicate_refinements += 1
            return
        base = self.store.read_image(iid) if iid in self.requests else None
        why = None
        if base is None:
            why = "an image this station has no thumbnail of"
        elif msg.layer != len(have) + 1:
            why = f"layer {msg.layer} while the station has {len(have)}"
        else:
            try:
                picture = compose(base, have + [msg.layer_data])
                if picture.shape[:2] != (msg.height_px, msg.width_px):
                    why = (
                        f"it composes to {picture.shape[1]}x{picture.shape[0]} px, not the "
                        f"{msg.width_px}x{msg.height_px} it declares"
                    )
            except ValueError as exc:
                why = str(exc)
        if why is not None:
            self.counters.refinements_dropped += 1
            log.warning("dropped refinement layer %d of image %d: %s", msg.layer, iid, why)
            return
        import io

        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(picture, "RGB").save(buf, "PNG")
        self.store.save_refinement(msg, now, buf.getvalue())
        self.layers[iid] = have + [msg.layer_data]
        self.counters.refinements += 1
        log.info(
            "refinement: image %d layer %d (%d bytes), now %dx%d px",
            iid,
            msg.layer,
            len(msg.layer_data),
            msg.width_px,
            msg.height_px,
        )
        self._show_operator(msg, now)

    def image_bytes(self, image_id: int) -> int:
        """Bytes of image ``image_id`` received so far: its thumbnail and every refinement layer."""
        base = self.requests.get(image_id, {}).get("jpeg_bytes", 0)
        return int(base) + sum(len(d) for d in self.layers.get(image_id, []))

    def request_detail(self, image_id: int, now: float) -> DetailRequest | None:
        """Ask the vehicle for the next refinement layer of ``image_id`` (None if unknown or at the last layer).

        Asking again for the same layer resends the same request (the vehicle answers it again)."""
        if image_id not in self.requests:
            return None
        layer = len(self.layers.get(image_id, [])) + 1
        if layer > MAX_LAYERS:
            return None
        msg = DetailRequest(
            mission_id=self.config.mission,
            image_id=image_id,
            layer=layer,
            max_bytes=self.config.refinement_bytes,
            stamp_s=now,
        )
        self.publish(msg)
        self.counters.detail_requests += 1
        log.info("more detail asked: image %d layer %d (<= %d bytes)", image_id, layer, self.config.refinement_bytes)
        return msg

    def _ask(self, req: LabelRequest, now: float) -> None:
        if req.image_id in self._asked:
            return
        try:
            self.operator.ask(req, now)
        except OperatorError as exc:
            self.counters.operator_errors += 1
            log.error("operator %s cannot answer: %s", self.operator.name, exc)
            return
        self._asked.add(req.image_id)

    def _on_ack(self, ack: Ack, now: float) -> None:
        self._last_vehicle_s = now
        self.counters.acks += 1
        self.store.save_ack(message_record(ack, received_s=now, received_utc=utc_now()))
        if ack.acked_type == "Label":
            if ack.acked_id not in self.acked:
                self.acked.add(ack.acked_id)
                self.counters.labels_acked += 1
            self._outstanding.pop(ack.acked_id, None)
        elif ack.acked_type == "OperatorCommand":
            for pc in self._commands:
                if pc.message is not None and pc.message.command_id == ack.acked_id and not pc.acked:
                    pc.acked = True
                    log.info("vehicle acknowledged scripted command %s", pc.scheduled.spec())

    # -- ticking ---------------------------------------------------------

    def step(self, now: float) -> None:
        """Collect answers, resend what is due, heartbeat, scripted commands, status line."""
        wanted = getattr(self.operator, "detail_wanted", None)
        if callable(wanted):  # a backend that asks for "more detail" (the web console's button, the image judge)
            for image_id in wanted():
                self.request_detail(int(image_id), now)
        for image_id, interesting in self.operator.poll(now):
            self._on_answer(image_id, bool(interesting), now)
        for iid, out in list(self._outstanding.items()):
            if now >= out.next_s:
                self.publish(out.label)
                out.blind = self._last_vehicle_s is None
                if out.sends:
                    self.counters.resends += 1
                    log.info("resent label for image %d (send %d, no ack yet)", iid, out.sends + 1)
                out.sends += 1
                out.next_s = now + out.interval_s
                out.interval_s = min(out.interval_s * 2.0, self.config.label_resend_max_s)
        self._step_commands(now)
        if now >= self._next_hb_s:
            self.publish(
                Heartbeat(mission_id=self.config.mission, node=self.config.node, stamp_s=now, seq=self._hb_seq)
            )
            self._hb_seq += 1
            # schedule from the grid, not from now, so a late step does not drift the rate
            self._next_hb_s = max(self._next_hb_s + self.config.heartbeat_period_s, now)
        if now >= self._next_status_s:
            log.info("status: %s", self.status_line(now))
            self.store.sync()  # telemetry is only flushed per line; make it durable now and then
            self._next_status_s = now + self.config.status_period_s

    def _on_answer(self, image_id: int, interesting: bool, now: float) -> None:
        if image_id in self.labels or image_id not in self.requests:
            self.counters.late_answers += 1
            return
        label = Label(
            mission_id=self.config.mission,
            image_id=image_id,
            interesting=interesting,
            operator=self.operator.name,
            stamp_s=now,
        )
        # On disk before on the wire: a label the vehicle may act on is never lost.
        self.store.save_label(message_record(label, logged_utc=utc_now()))
        self.labels[image_id] = label
        self.publish(label)
        self.counters.labels_sent += 1
        self._outstanding[image_id] = _Outstanding(
            label,
            next_s=now + self.config.label_resend_s,
            interval_s=min(2.0 * self.config.label_resend_s, self.config.label_resend_max_s),
            blind=self._last_vehicle_s is None,
        )
        log.info(
            "label: image %d %s (by %s)",
            image_id,
            "interesting" if interesting else "not interesting",
            self.operator.name,
        )

    def _step_commands(self, now: float) -> None:
        for pc in self._commands:
            if pc.acked or now < pc.scheduled.at_s or pc.sends >= self.config.command_max_attempts:
                continue
            if pc.message is None:
                pc.message = OperatorCommand(
                    mission_id=self.config.mission,
                    command_id=secrets.randbits(63),
                    stamp_s=now,
                    command=pc.scheduled.command,
                    selector=pc.scheduled.selector,
                )
                self.store.save_command(
                    message_record(
                        pc.message, script_index=pc.index, scheduled=pc.scheduled.spec(), logged_utc=utc_now()
                    )
                )
                log.info("scripted command %s (command_id %d)", pc.scheduled.spec(), pc.message.command_id)
            elif now < pc.next_s:
                continue
            self.publish(pc.message)
            pc.sends += 1
            self.counters.commands_sent += 1
            pc.next_s = now + self.config.command_resend_s
            if pc.sends >= self.config.command_max_attempts:
                log.warning(
                    "scripted command %s: %d sends, no acknowledgement; giving up", pc.scheduled.spec(), pc.sends
                )

    def next_deadline(self) -> float:
        """Earliest mission time at which :meth:`step` has timed work (the operator may answer sooner)."""
        times = [self._next_hb_s, self._next_status_s]
        times += [o.next_s for o in self._outstanding.values()]
        times += [
            pc.scheduled.at_s if pc.message is None else pc.next_s
            for pc in self._commands
            if not pc.acked and pc.sends < self.config.command_max_attempts
        ]
        return min(times)

    @property
    def unacked(self) -> list[int]:
        return sorted(self._outstanding)

    @property
    def awaiting_operator(self) -> list[int]:
        return sorted(set(self.requests) - set(self.labels))

    def status_line(self, now: float) -> str:
        c = self.counters
        heard = "never" if self._last_vehicle_s is None else f"{now - self._last_vehicle_s:.1f}s ago"
        return (
            f"requests={len(self.requests)} (+{c.duplicate_requests} dup) awaiting_operator="
            f"{len(self.awaiting_operator)} labels={len(self.labels)} unacked={len(self._outstanding)} "
            f"sent={c.labels_sent} resends={c.resends} acks={c.acks} telemetry={c.telemetry} "
            f"malformed={c.malformed} operator_errors={c.operator_errors} vehicle_heard={heard}"
        )

    def close(self) -> None:
        self.store.close()
        close_operator = getattr(self.operator, "close", None)
        if callable(close_operator):  # e.g. the web operator's HTTP server
            close_operator()
