"""What the vehicle must not lose: observations, full images, label requests, labels.

Theory of operation: append-only JSON-lines files in the mission's data folder,
each record written in one ``write`` and fsync'ed, so a crash loses at most the
record being written and a torn last line is skipped on reading. Full images
are PNG files (lossless; thumbnails for the link are made from them). On
restart :meth:`VehicleStore.load` returns everything needed to rebuild the
executive (see :meth:`vehicle.executive.Executive.restore`).

Files: ``observations.jsonl`` (image id, time, cell, pose), ``images/<id>.png``,
``requests.jsonl`` (what was sent for labelling, when, why), ``labels.jsonl``
(labels applied), ``commands.jsonl`` (operator commands obeyed).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


def append_jsonl(path: Path, record: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    with path.open() as f:
        for n, line in enumerate(f, 1):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                log.warning("%s:%d: skipping a torn or malformed line", path, n)
    return out


@dataclass
class StoredMission:
    observations: list[dict] = field(default_factory=list)
    requests: list[dict] = field(default_factory=list)
    labels: list[dict] = field(default_factory=list)
    commands: list[dict] = field(default_factory=list)


class VehicleStore:
    def __init__(self, data_dir: str | Path) -> None:
        self.dir = Path(data_dir)
        self.images = self.dir / "images"

    def setup(self) -> None:
        self.images.mkdir(parents=True, exist_ok=True)

    def load(self) -> StoredMission:
        return StoredMission(observations=read_jsonl(self.dir / "observations.jsonl"),
                             requests=read_jsonl(self.dir / "requests.jsonl"),
                             labels=read_jsonl(self.dir / "labels.jsonl"),
                             commands=read_jsonl(self.dir / "commands.jsonl"))

    def save_observation(self, record: dict, rgb: np.ndarray | None) -> None:
        if rgb is not None:
            from PIL import Image
            tmp = self.images / f".{record['image_id']}.png.tmp"
            Image.fromarray(rgb).save(tmp, format="PNG")
            os.replace(tmp, self.images / f"{record['image_id']}.png")
        append_jsonl(self.dir / "observations.jsonl", record)

    def load_image(self, image_id: int) -> np.ndarray | None:
        path = self.images / f"{image_id}.png"
        if not path.exists():
            return None
        from PIL import Image
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))

    def save_request(self, record: dict) -> None:
        append_jsonl(self.dir / "requests.jsonl", record)

    def save_label(self, record: dict) -> None:
        append_jsonl(self.dir / "labels.jsonl", record)

    def save_command(self, record: dict) -> None:
        append_jsonl(self.dir / "commands.jsonl", record)
