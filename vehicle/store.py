"""What the vehicle must not lose: observations, full images, label requests, labels.

Theory of operation: append-only JSON-lines files in the mission's data folder
(:mod:`shared.jsonl`, the format the station and the study use too), each
record written in one ``write`` and fsync'ed, so a crash loses at most the
record being written; a torn last line is skipped on reading and cut off the
file before the next append (so that append is not glued onto it). Full images
are PNG files (lossless; thumbnails for the link are made from them). On
restart :meth:`VehicleStore.load` returns everything needed to rebuild the
executive (see :meth:`vehicle.executive.Executive.restore`).

Files: ``observations.jsonl`` (image id, time, cell, pose), ``images/<id>.png``,
``requests.jsonl`` (what was sent for labelling, when, why), ``labels.jsonl``
(labels applied), ``commands.jsonl`` (operator commands obeyed).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from corobot.shared import jsonl

log = logging.getLogger(__name__)

#: Kept for readers of the vehicle's files (sim.rehearsal.report): the one shared reader.
read_jsonl = jsonl.read

FILES = ("observations.jsonl", "requests.jsonl", "labels.jsonl", "commands.jsonl")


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
        # one appender per file, opened on its first append (which cuts a torn tail off first)
        self._appenders = {name: jsonl.Appender(self.dir / name) for name in FILES}

    def setup(self) -> None:
        self.images.mkdir(parents=True, exist_ok=True)

    def load(self) -> StoredMission:
        return StoredMission(
            observations=jsonl.read(self.dir / "observations.jsonl"),
            requests=jsonl.read(self.dir / "requests.jsonl"),
            labels=jsonl.read(self.dir / "labels.jsonl"),
            commands=jsonl.read(self.dir / "commands.jsonl"),
        )

    def _append(self, name: str, record: dict) -> None:
        self._appenders[name].append(record)

    def close(self) -> None:
        """Close the files (every append was already fsynced); appending again reopens them."""
        for a in self._appenders.values():
            a.close()

    def save_observation(self, record: dict, rgb: np.ndarray | None) -> None:
        if rgb is not None:
            from PIL import Image

            tmp = self.images / f".{record['image_id']}.png.tmp"
            with open(tmp, "wb") as f:  # on disk before the line that names it
                # zlib level 1: lossless all the same, about 20 % larger and 2-3x less CPU than the default 6
                # (a 128 px image: ~2.5 ms against ~6.5 a step; benchmarks/bench_vehicle_footprint.py)
                Image.fromarray(rgb).save(f, format="PNG", compress_level=1)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.images / f"{record['image_id']}.png")
        self._append("observations.jsonl", record)

    def load_image(self, image_id: int) -> np.ndarray | None:
        path = self.images / f"{image_id}.png"
        if not path.exists():
            return None
        from PIL import Image

        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))

    def save_request(self, record: dict) -> None:
        self._append("requests.jsonl", record)

    def save_label(self, record: dict) -> None:
        self._append("labels.jsonl", record)

    def save_command(self, record: dict) -> None:
        self._append("commands.jsonl", record)
