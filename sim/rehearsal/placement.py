"""Where a folder rehearsal's images were placed, against the simulator's ground truth.

With ``corobot rehearse --camera-source folder`` the simulator writes each still's true pose to
``stills-truth.jsonl`` (sim/world/stills.py) and the vehicle stores where it placed each image it
observed, with the still's file name (``camera.file`` in ``vehicle/observations.jsonl``).
:func:`camera_placement` sets the two side by side: how many images landed in the true cell, the
position error, and its component along the heading (a timing error shows there: positive = the
image was taken to be later than it was).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["camera_placement"]


def camera_placement(out: str | Path, cell_size_m: float = 2.0) -> dict:
    """``observed``, ``in_true_cell``, ``error_m`` and ``along_m`` (arrays, metres) for mission folder ``out``."""
    out = Path(out)
    truth = {}
    for line in (out / "stills-truth.jsonl").read_text().splitlines():
        r = json.loads(line)
        truth[r["file"]] = r
    hits, err, along = 0, [], []
    observed = 0
    for line in (out / "vehicle" / "observations.jsonl").read_text().splitlines():
        o = json.loads(line)
        t = truth.get((o.get("camera") or {}).get("file"))
        if t is None:
            continue
        observed += 1
        true_cell = (round(t["north_m"] / cell_size_m), round(t["east_m"] / cell_size_m))
        hits += tuple(o["cell"]) == true_cell
        dn, de = o["north_m"] - t["north_m"], o["east_m"] - t["east_m"]
        err.append(math.hypot(dn, de))
        along.append(dn * math.cos(t["heading_rad"]) + de * math.sin(t["heading_rad"]))
    return {"observed": observed, "in_true_cell": hits, "error_m": np.array(err), "along_m": np.array(along)}
