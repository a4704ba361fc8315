"""What the operator console shows besides the questions: mission state, track, where images were taken, the link.

Theory of operation
-------------------
:class:`MissionView` is a pure record, fed by the station (through the
operator backend's optional ``observe(message, now)``; see
:mod:`topside.operators`) with every message heard from the vehicle, and by
the web operator with the labels it hands to the station. It never reads a
clock and does no I/O; :meth:`MissionView.restore` rebuilds it from what the
station's store read at start (``requests``/``labels``/``acks``/``telemetry``
``.jsonl``), so a restarted station shows the same history, track and images.

One time base: every ``*_s`` here is the station's mission time (seconds),
the ``now`` the station passes with each message -- the same clock that
stamps ``received_s`` in ``requests.jsonl`` and ``stamp_s`` of each Label.
Wall-clock UTC appears only as text for people (``*_utc``).

* **Track**: Telemetry positions (north, east metres), a point kept when it is
  at least :data:`TRACK_MIN_STEP_M` from the last one kept; at
  :data:`TRACK_MAX_POINTS` every other point is dropped (older history
  coarser, memory bounded, the newest point always kept).
* **State**: the newest of Telemetry (state, step, reward counts, labels known,
  queries pending, link queue, autopilot) and MissionStatus (state, step,
  detail). ``done``/``aborted`` end the mission: :attr:`ended`.
* **Link**: vehicle -> topside, when anything (and each kind) was last heard;
  topside -> vehicle, labels sent, the last one acknowledged and those not yet
  acknowledged (the vehicle acks each Label it receives).

Messages it does not know are ignored, so a backend can hand it anything.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, TypeGuard

from corobot.shared.messages import Ack, Heartbeat, LabelRequest, MissionState, MissionStatus, Telemetry

__all__ = ["MissionView", "explain_why", "TRACK_MAX_POINTS", "TRACK_MIN_STEP_M"]

#: The track never holds more points than this (every other one is dropped when full).
TRACK_MAX_POINTS = 2000
#: A new track point is kept only this far (metres) from the last kept one.
TRACK_MIN_STEP_M = 0.2

_ENDED = (MissionState.DONE.value, MissionState.ABORTED.value)
_RESTORABLE = {"Telemetry": Telemetry, "MissionStatus": MissionStatus}
_TELEMETRY_FIELDS = (
    "north_m",
    "east_m",
    "depth_m",
    "heading_rad",
    "mission_step",
    "reward_collected",
    "reward_estimated",
    "labels_known",
    "queries_pending",
    "queue_depth",
    "state",
    "autopilot_ok",
)


def _finite(x: Any) -> TypeGuard[float]:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def explain_why(selector: str, utility: float | None, rank_of: int | None) -> str:
    """One line, in words, of why the vehicle sent this image (its selector, the score it ranked by)."""
    u = utility if _finite(utility) else None
    tied = u is not None and abs(u) < 1e-9
    if selector == "regret":
        text = (
            "Sent because knowing its label is expected to change the planned route most (regret: "
            f"{u:.3g} more interesting cells expected on the route)"
            if u is not None and not tied
            else "Sent by regret, but no label is expected to change the planned route yet (utility 0): "
            "the candidates tied and the oldest was sent"
        )
    elif selector == "infogain":
        text = (
            "Sent because its label is expected to teach the vehicle most about where the interesting "
            f"places are (information gain {u:.3g} nats: the drop in the map's summed entropy)"
            if u is not None and not tied
            else "Sent by information gain, but no label is expected to change the map yet (utility 0): "
            "the candidates tied and the oldest was sent"
        )
    elif selector == "entropy":
        text = (
            "Sent because the vehicle is least sure whether it is interesting (uncertainty "
            f"{u / math.log(2):.0%} of the most possible)"
            if u is not None
            else "Sent because the vehicle is least sure whether it is interesting (entropy)"
        )
    elif selector == "uniform":
        text = "Sent because it is the newest image (uniform: the latest image whenever a request is due)"
    elif selector == "random":
        text = "Picked at random among the unlabelled images (random: the baseline selector)"
    else:
        text = f"Sent by the {selector} selector" + (f" (utility {u:.3g})" if u is not None else "")
    if rank_of is not None and rank_of > 1:
        text += (
            f"; all {rank_of} candidates tied"
            if tied and selector in ("regret", "infogain")
            else f"; {'one' if selector == 'random' else 'best'} of {rank_of} candidates"
        )
    elif rank_of == 1:
        text += "; the only candidate"
    return text


class MissionView:
    """Mission state, track, image positions and link status; see the module docstring.

    ``area``: the survey area as ``{"nx", "ny", "cell_size_m", "origin_north_m", "origin_east_m"}``
    (drawn on the map), or None (the map then fits what the vehicle reported).
    """

    def __init__(self, *, area: dict[str, float] | None = None) -> None:
        self.area = dict(area) if area is not None else None
        self.track: list[tuple[float, float, float]] = []  # (t_s, north_m, east_m)
        self.images: dict[int, dict[str, Any]] = {}  # image_id -> where and when it was taken, why
        self.labels: dict[int, dict[str, Any]] = {}  # image_id -> label sent (interesting, sent_s, acked_s)
        self.telemetry: dict[str, Any] | None = None  # newest Telemetry fields + received_s
        self.status: dict[str, Any] | None = None  # newest MissionStatus + received_s
        self.heard_s: dict[str, float] = {}  # kind of message -> when last heard
        self.last_label_acked_s: float | None = None
        self._seq = 0  # order labels were given in

    # -- inputs ------------------------------------------------------------

    def observe(self, msg: object, now: float) -> None:
        """A message heard from the vehicle at mission time ``now``; unknown types are ignored."""
        if isinstance(msg, Telemetry):
            self._telemetry({f: getattr(msg, f) for f in _TELEMETRY_FIELDS} | {"stamp_s": msg.stamp_s}, now)
            kind = "telemetry"
        elif isinstance(msg, MissionStatus):
            self._status({"state": msg.state, "step": msg.step, "detail": msg.detail, "stamp_s": msg.stamp_s}, now)
            kind = "status"
        elif isinstance(msg, Heartbeat):
            kind = "heartbeat"
        elif isinstance(msg, LabelRequest):
            self.add_image(msg, now)
            kind = "request"
        elif isinstance(msg, Ack):
            if msg.acked_type == "Label":
                self._acked(msg.acked_id, now)
            kind = "ack"
        else:
            return
        self.heard_s[kind] = now

    def add_image(self, req: LabelRequest, received_s: float) -> None:
        """Where and why image ``req.image_id`` was taken (first report wins: it keeps its first receive time)."""
        self.images.setdefault(
            req.image_id,
            {
                "image_id": req.image_id,
                "north_m": req.north_m,
                "east_m": req.east_m,
                "cell_ix": req.cell_ix,
                "cell_iy": req.cell_iy,
                "stamp_s": req.stamp_s,
                "received_s": float(received_s),
                "selector": req.selector,
                "utility": req.utility,
                "rank_of": req.rank_of,
            },
        )

    def label_sent(self, image_id: int, interesting: bool, now: float, *, utc: str = "") -> None:
        """The station was handed this label at ``now`` (it stores it, then sends it)."""
        self._seq += 1
        self.labels.setdefault(
            image_id,
            {
                "image_id": image_id,
                "interesting": bool(interesting),
                "sent_s": float(now),
                "sent_utc": utc,
                "acked_s": None,
                "seq": self._seq,
            },
        )

    def _acked(self, image_id: int, now: float) -> None:
        label = self.labels.get(image_id)
        if label is not None and label["acked_s"] is None:
            label["acked_s"] = float(now)
        self.last_label_acked_s = float(now)

    def _telemetry(self, fields: dict[str, Any], now: float) -> None:
        fields["state"] = str(getattr(fields["state"], "value", fields["state"]))
        self.telemetry = fields | {"received_s": float(now)}
        n, e = fields["north_m"], fields["east_m"]
        if not (_finite(n) and _finite(e)):
            return
        if self.track and math.hypot(n - self.track[-1][1], e - self.track[-1][2]) < TRACK_MIN_STEP_M:
            return
        self.track.append((float(now), float(n), float(e)))
        if len(self.track) > TRACK_MAX_POINTS:
            newest = self.track[-1]
            self.track = self.track[:-1:2] + [newest]

    def _status(self, fields: dict[str, Any], now: float) -> None:
        fields["state"] = str(getattr(fields["state"], "value", fields["state"]))
        self.status = fields | {"received_s": float(now)}

    # -- restart -------------------------------------------------------------

    def restore(
        self,
        requests: dict[int, dict[str, Any]],
        labels: dict[int, dict[str, Any]],
        acks: list[dict[str, Any]],
        telemetry: list[dict[str, Any]],
    ) -> None:
        """Rebuild from the station's records (``topside.store.Loaded`` and ``read_telemetry``); bad records skipped."""
        for iid, rec in requests.items():
            if not all(_finite(rec.get(k)) for k in ("north_m", "east_m")) or not all(
                isinstance(rec.get(k), int) for k in ("cell_ix", "cell_iy")
            ):
                continue
            self.images.setdefault(
                iid,
                {
                    "image_id": iid,
                    "north_m": rec["north_m"],
                    "east_m": rec["east_m"],
                    "cell_ix": rec.get("cell_ix"),
                    "cell_iy": rec.get("cell_iy"),
                    "stamp_s": rec.get("stamp_s"),
                    "received_s": rec.get("received_s") if _finite(rec.get("received_s")) else None,
                    "selector": rec.get("selector"),
                    "utility": rec.get("utility"),
                    "rank_of": rec.get("rank_of"),
                },
            )
        for iid, rec in labels.items():
            sent_s = rec.get("stamp_s")
            self._seq += 1  # labels.jsonl is in the order they were given
            self.labels.setdefault(
                iid,
                {
                    "image_id": iid,
                    "interesting": bool(rec.get("interesting")),
                    "sent_s": float(sent_s) if _finite(sent_s) else None,
                    "sent_utc": str(rec.get("logged_utc") or ""),
                    "acked_s": None,
                    "seq": self._seq,
                },
            )
        for rec in acks:
            t = rec.get("received_s")
            if rec.get("acked_type") == "Label" and isinstance(rec.get("acked_id"), int) and _finite(t):
                self._acked(rec["acked_id"], t)
                self.heard_s["ack"] = max(self.heard_s.get("ack", t), t)
        for rec in telemetry:
            t, kind = rec.get("received_s"), rec.get("type")
            cls = _RESTORABLE.get(kind) if isinstance(kind, str) else None
            if cls is None or not _finite(t):
                continue
            try:  # the message's own checks: a hand-edited or damaged line is skipped, never shown
                msg = cls(**{f.name: rec[f.name] for f in dataclasses.fields(cls)})
            except (KeyError, TypeError, ValueError):
                continue
            self.observe(msg, float(t))

    # -- output ----------------------------------------------------------------

    @property
    def mission(self) -> dict[str, Any] | None:
        """The newest of Telemetry and MissionStatus, merged: state, step, counts, detail; None if never heard."""
        tel, st = self.telemetry, self.status
        if tel is None and st is None:
            return None
        out: dict[str, Any] = dict(tel or {})
        out.pop("received_s", None)
        if tel is not None:
            out["step"] = tel["mission_step"]
            out["telemetry_heard_s"] = tel["received_s"]  # this station's time of the counts above
        if st is not None and (tel is None or st["received_s"] >= tel["received_s"]):
            out.update(state=st["state"], step=st["step"])
        out["detail"] = st["detail"] if st is not None else ""
        out["heard_s"] = max(x["received_s"] for x in (tel, st) if x is not None)
        return out

    @property
    def ended(self) -> bool:
        """The vehicle said its mission is done or aborted: it will take no more labels."""
        m = self.mission
        return m is not None and m.get("state") in _ENDED

    def link(self, now: float) -> dict[str, Any]:
        heard = max(self.heard_s.values(), default=None)
        unacked = sorted(i for i, rec in self.labels.items() if rec["acked_s"] is None)
        return {
            "vehicle_heard_s": heard,
            "vehicle_heard_ago_s": None if heard is None else max(0.0, now - heard),
            "heard_s": dict(self.heard_s),
            "labels_sent": len(self.labels),
            "labels_acked": len(self.labels) - len(unacked),
            "unacked": unacked,
            "last_label_acked_s": self.last_label_acked_s,
            "last_label_acked_ago_s": None
            if self.last_label_acked_s is None
            else max(0.0, now - self.last_label_acked_s),
        }

    def snapshot(self, now: float) -> dict[str, Any]:
        """JSON-able: area, track ``[[north_m, east_m], ...]``, images (where, and their label), mission, link.

        Map coordinates are rounded to centimetres: the page fetches this every second, and a float32's
        seventeen digits would be most of the bytes.
        """
        images = []
        for iid in sorted(self.images):
            rec = self.images[iid]
            label = self.labels.get(iid)
            images.append(
                {
                    "image_id": iid,
                    "north_m": round(rec["north_m"], 2),
                    "east_m": round(rec["east_m"], 2),
                    "cell_ix": rec.get("cell_ix"),
                    "cell_iy": rec.get("cell_iy"),
                    "interesting": None if label is None else label["interesting"],
                }
            )
        return {
            "area": self.area,
            "track": [[round(n, 2), round(e, 2)] for _, n, e in self.track],
            "images": images,
            "mission": self.mission,
            "ended": self.ended,
            "link": self.link(now),
        }
