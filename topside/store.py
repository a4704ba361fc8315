"""The topside station's persistence: one data directory of JSON-lines logs and JPEG files.

Theory of operation
-------------------
Layout of ``<data>/``::

    images/<image_id>.jpg   the thumbnail of each LabelRequest, exactly the bytes received
                            (a JPEG or a WebP: the vehicle's codec chooses; browsers sniff either)
    images/<image_id>.layer<n>.bin   refinement layer n of that image, exactly the bytes received
    images/<image_id>.view.png       the picture with every layer applied (what the console shows)
    refinements.jsonl       one line per refinement layer applied (written after its file)
    requests.jsonl          one line per distinct LabelRequest: every field but the JPEG,
                            plus receive time (mission s and UTC) and the JPEG's path and size
    labels.jsonl            one line per Label the station decided (the published message's
                            fields plus UTC time); written and fsynced BEFORE the Label is sent
    acks.jsonl              one line per Ack received from the vehicle (and dedup'd sends)
    commands.jsonl          one line per OperatorCommand the station published itself
    telemetry.jsonl         Telemetry and MissionStatus, one JSON object per line ("type" says which)
    topside.log             the process log (written by the shell, not here)

Every line is a JSON object with a ``"type"`` key naming the message type.
Appends to requests/labels/acks/commands are flushed and ``fsync``-ed, so
what the station acted on survives a crash or power cut; telemetry is
flushed per line and fsynced on :meth:`Store.sync` and :meth:`Store.close`.

The files are :mod:`shared.jsonl` files (the format the vehicle and the study
use too). A crash can tear the last line of a file. :meth:`Store.load` keeps
every line that parses and counts a torn *last* line; :meth:`Store.open` then
cuts it off the file before the first append (so that append starts on a
fresh line); a bad line in the middle is skipped and counted (the file is left
as it is).

Invariant: an ``images/<id>.jpg`` is written (atomically, via rename) and
fsynced before its line in ``requests.jsonl``, so a request on record always
has its image.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from corobot.shared import jsonl
from corobot.shared.codec import type_name
from corobot.shared.messages import LabelRequest, Message

__all__ = ["Store", "Loaded", "message_record", "request_from_record", "utc_now", "PLACEHOLDER_JPEG", "read_telemetry"]

log = logging.getLogger(__name__)

REQUESTS = "requests.jsonl"
LABELS = "labels.jsonl"
ACKS = "acks.jsonl"
COMMANDS = "commands.jsonl"
TELEMETRY = "telemetry.jsonl"
REFINEMENTS = "refinements.jsonl"
IMAGES = "images"
#: Stands in for a stored request whose image file went missing (SOI + EOI markers).
PLACEHOLDER_JPEG = b"\xff\xd8\xff\xd9"


def utc_now() -> str:
    """Wall-clock UTC, ISO 8601 with milliseconds (for people reading the logs, never for logic)."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "value") and isinstance(getattr(value, "value"), str):  # StrEnum
        return value.value
    return value


def message_record(msg: Message, **extra: Any) -> dict[str, Any]:
    """``{"type": <name>, <field>: <value>, ...}`` of a message, JPEG bytes left out."""
    record: dict[str, Any] = {"type": type_name(msg)}
    for f in dataclasses.fields(msg):
        if f.name in ("jpeg", "layer_data"):  # image bytes live in files, not in the logs
            continue
        record[f.name] = _jsonable(getattr(msg, f.name))
    record.update(extra)
    return record


def request_from_record(record: dict[str, Any], jpeg: bytes) -> LabelRequest:
    """Rebuild the LabelRequest a ``requests.jsonl`` record describes (ValueError if it is invalid)."""
    names = {f.name for f in dataclasses.fields(LabelRequest)}
    kwargs = {k: v for k, v in record.items() if k in names and k != "jpeg"}
    if kwargs.get("topics") is not None:
        kwargs["topics"] = tuple(kwargs["topics"])
    return LabelRequest(**kwargs, jpeg=jpeg)


@dataclass
class Loaded:
    """What a data directory held at startup."""

    requests: dict[int, dict[str, Any]] = field(default_factory=dict)  # image_id -> record
    labels: dict[int, dict[str, Any]] = field(default_factory=dict)  # image_id -> record (first wins)
    acked_labels: set[int] = field(default_factory=set)  # image_ids whose Label was acked
    acks: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    refinements: dict[int, list[dict[str, Any]]] = field(default_factory=dict)  # image_id -> layers 1, 2, ... in order
    bad_lines: int = 0
    torn_lines: int = 0


def read_telemetry(data_dir: str | Path) -> list[dict[str, Any]]:
    """The Telemetry and MissionStatus records of ``<data_dir>/telemetry.jsonl``, oldest first; never writes."""
    return [
        rec
        for rec in jsonl.scan(Path(data_dir) / TELEMETRY).records
        if rec.get("type") in ("Telemetry", "MissionStatus")
    ]


class Store:
    """Append-only JSON-lines files and image files under ``data_dir``."""

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir)
        self.images_dir = self.data_dir / IMAGES
        self._files: dict[str, jsonl.Appender] = {}

    # -- startup ---------------------------------------------------------

    def open(self) -> Loaded:
        """Create the directory if needed, load what is there, open the files for appending."""
        self.images_dir.mkdir(parents=True, exist_ok=True)
        loaded = self.load()
        for name in (REQUESTS, LABELS, ACKS, COMMANDS, TELEMETRY, REFINEMENTS):
            # telemetry is flushed per line, fsynced on sync()/close(); the rest on every append
            self._files[name] = jsonl.Appender(
                self.data_dir / name, sync=name != TELEMETRY, allow_nan=False, compact=True
            ).open()
        return loaded

    def _read_lines(self, name: str, loaded: Loaded) -> list[dict[str, Any]]:
        found = jsonl.scan(self.data_dir / name)  # reads only: the appender cuts a torn tail in open()
        loaded.bad_lines += len(found.bad_lines)
        loaded.torn_lines += int(found.torn)
        return found.records

    def load(self) -> Loaded:
        loaded = Loaded()
        for rec in self._read_lines(REQUESTS, loaded):
            iid = rec.get("image_id")
            if isinstance(iid, int):
                loaded.requests.setdefault(iid, rec)
        for rec in self._read_lines(LABELS, loaded):
            iid = rec.get("image_id")
            if isinstance(iid, int) and isinstance(rec.get("interesting"), bool):
                loaded.labels.setdefault(iid, rec)
        for rec in self._read_lines(ACKS, loaded):
            loaded.acks.append(rec)
            if rec.get("acked_type") == "Label" and isinstance(rec.get("acked_id"), int):
                loaded.acked_labels.add(rec["acked_id"])
        loaded.commands = self._read_lines(COMMANDS, loaded)
        for rec in self._read_lines(REFINEMENTS, loaded):
            iid, layer = rec.get("image_id"), rec.get("layer")
            if isinstance(iid, int) and isinstance(layer, int):
                layers = loaded.refinements.setdefault(iid, [])
                if layer == len(layers) + 1:  # applied in order when written; anything else is not ours
                    layers.append(rec)
        return loaded

    def read_layer(self, image_id: int, layer: int) -> bytes | None:
        try:
            return (self.images_dir / f"{image_id}.layer{layer}.bin").read_bytes()
        except FileNotFoundError:
            return None

    def _write_atomic(self, rel: str, data: bytes) -> None:
        final = self.data_dir / rel
        tmp = final.with_name(final.name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)

    def save_refinement(self, msg, received_s: float, view_png: bytes) -> dict[str, Any]:
        """Write the layer's bytes and the refined view (atomically, fsynced), then its line (fsynced)."""
        rel = f"{IMAGES}/{msg.image_id}.layer{msg.layer}.bin"
        self._write_atomic(rel, msg.layer_data)
        self._write_atomic(f"{IMAGES}/{msg.image_id}.view.png", view_png)
        record = message_record(
            msg, received_s=received_s, received_utc=utc_now(), layer_path=rel, layer_bytes=len(msg.layer_data)
        )
        self._append(REFINEMENTS, record, sync=True)
        return record

    def read_image(self, image_id: int) -> bytes | None:
        try:
            return (self.images_dir / f"{image_id}.jpg").read_bytes()
        except FileNotFoundError:
            return None

    # -- appends ---------------------------------------------------------

    def _append(self, name: str, record: dict[str, Any], *, sync: bool) -> None:
        appender = self._files[name]
        assert appender.fsync_each == sync
        appender.append(record)

    def save_request(self, request: LabelRequest, received_s: float) -> dict[str, Any]:
        """Write the image (atomically, fsynced), then its metadata line (fsynced). Returns the record."""
        rel = f"{IMAGES}/{request.image_id}.jpg"
        final = self.data_dir / rel
        tmp = final.with_suffix(".jpg.tmp")
        with open(tmp, "wb") as f:
            f.write(request.jpeg)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
        record = message_record(
            request, received_s=received_s, received_utc=utc_now(), jpeg_path=rel, jpeg_bytes=len(request.jpeg)
        )
        self._append(REQUESTS, record, sync=True)
        return record

    def save_label(self, record: dict[str, Any]) -> None:
        self._append(LABELS, record, sync=True)

    def save_ack(self, record: dict[str, Any]) -> None:
        self._append(ACKS, record, sync=True)

    def save_command(self, record: dict[str, Any]) -> None:
        self._append(COMMANDS, record, sync=True)

    def save_telemetry(self, record: dict[str, Any]) -> None:
        self._append(TELEMETRY, record, sync=False)

    def sync(self) -> None:
        for appender in self._files.values():
            appender.sync()

    def close(self) -> None:
        try:
            for appender in self._files.values():
                appender.close()
        finally:
            self._files.clear()
