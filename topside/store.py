"""The topside station's persistence: one data directory of JSON-lines logs and JPEG files.

Theory of operation
-------------------
Layout of ``<data>/``::

    images/<image_id>.jpg   the thumbnail of each LabelRequest, exactly the bytes received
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

A crash can tear the last line of a file. :meth:`Store.load` keeps every
line that parses; a torn *last* line is cut off the file (so the next append
starts on a fresh line) and counted; a bad line in the middle is skipped and
counted (the file is left as it is).

Invariant: an ``images/<id>.jpg`` is written (atomically, via rename) and
fsynced before its line in ``requests.jsonl``, so a request on record always
has its image.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

from shared.codec import type_name
from shared.messages import LabelRequest, Message

__all__ = ["Store", "Loaded", "message_record", "request_from_record", "utc_now", "PLACEHOLDER_JPEG"]

log = logging.getLogger(__name__)

REQUESTS = "requests.jsonl"
LABELS = "labels.jsonl"
ACKS = "acks.jsonl"
COMMANDS = "commands.jsonl"
TELEMETRY = "telemetry.jsonl"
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
        if f.name == "jpeg":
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

    requests: dict[int, dict[str, Any]] = field(default_factory=dict)   # image_id -> record
    labels: dict[int, dict[str, Any]] = field(default_factory=dict)     # image_id -> record (first wins)
    acked_labels: set[int] = field(default_factory=set)                 # image_ids whose Label was acked
    acks: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    bad_lines: int = 0
    torn_lines: int = 0


class Store:
    """Append-only JSON-lines files and image files under ``data_dir``."""

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir)
        self.images_dir = self.data_dir / IMAGES
        self._files: dict[str, IO[str]] = {}

    # -- startup ---------------------------------------------------------

    def open(self) -> Loaded:
        """Create the directory if needed, load what is there, open the files for appending."""
        self.images_dir.mkdir(parents=True, exist_ok=True)
        loaded = self.load()
        for name in (REQUESTS, LABELS, ACKS, COMMANDS, TELEMETRY):
            self._files[name] = open(self.data_dir / name, "a", encoding="utf-8")
        return loaded

    def _read_lines(self, name: str, loaded: Loaded) -> list[dict[str, Any]]:
        path = self.data_dir / name
        if not path.exists():
            return []
        raw = path.read_bytes()
        records: list[dict[str, Any]] = []
        lines = raw.split(b"\n")
        tail = lines.pop()  # b"" if the file ends with a newline, else the torn last line
        for i, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                if not isinstance(obj, dict):
                    raise ValueError("not an object")
            except ValueError:
                loaded.bad_lines += 1
                log.warning("%s line %d is not a JSON object; skipped", path, i + 1)
                continue
            records.append(obj)
        if tail:
            try:
                obj = json.loads(tail)
                if not isinstance(obj, dict):
                    raise ValueError("not an object")
                records.append(obj)
                with open(path, "ab") as f:  # complete it, so the next append starts a new line
                    f.write(b"\n")
            except ValueError:
                loaded.torn_lines += 1
                log.warning("%s: last line torn (%d bytes, probably a crash mid-write); cut off", path, len(tail))
                with open(path, "r+b") as f:
                    f.truncate(len(raw) - len(tail))
        return records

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
        return loaded

    def read_image(self, image_id: int) -> bytes | None:
        try:
            return (self.images_dir / f"{image_id}.jpg").read_bytes()
        except FileNotFoundError:
            return None

    # -- appends ---------------------------------------------------------

    def _append(self, name: str, record: dict[str, Any], *, sync: bool) -> None:
        f = self._files[name]
        f.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        f.flush()
        if sync:
            os.fsync(f.fileno())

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
        record = message_record(request, received_s=received_s, received_utc=utc_now(),
                                jpeg_path=rel, jpeg_bytes=len(request.jpeg))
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
        for f in self._files.values():
            f.flush()
            os.fsync(f.fileno())

    def close(self) -> None:
        for f in self._files.values():
            try:
                f.flush()
                os.fsync(f.fileno())
            finally:
                f.close()
        self._files.clear()
