"""The field's camera path against the simulator's camera query, on the same worlds: same outcome?

    .venv/bin/python benchmarks/compare_camera_sources.py [--worlds 0,1,2] [--steps 150] [--time-scale 20]

For each world ``voronoi:S`` runs two default rehearsals (learned observation, oracle bot, whoi-psk5),
one with ``--camera-source sim`` (the simulator answers the vehicle's image query with the image at its
pose) and one with ``--camera-source folder`` (the simulator writes EXIF-timed stills, ``corobot camera
folder:`` serves them, the vehicle places each from its pose history), with the same seeds. Prints, per
world and camera, the reward rate (interesting cells visited per step), labels applied onboard and how
many matched the truth; then the paired differences folder - sim with their mean and a 95 % t interval.
"Same outcome within noise" holds where that interval contains 0; with three worlds the interval is wide,
so the per-world rows say as much. The rehearsals are separate processes on the wall clock: two runs of
the same camera on the same world differ too (``--repeat-sim`` measures that noise).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("reward_rate", "labels_applied_onboard", "labels_matching_truth")


def rehearse(out: Path, world: int, camera: str, steps: int, time_scale: float) -> dict:
    argv = [sys.executable, "-m", "corobot", "rehearse", "--world", f"voronoi:{world}", "--seed", str(world)]
    argv += ["--camera-source", camera, "--steps", str(steps), "--time-scale", str(time_scale), "--out", str(out)]
    argv += ["--no-record"]
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"rehearsal {camera} on voronoi:{world} failed ({proc.returncode}): {proc.stdout[-800:]}")
    return json.loads((out / "summary.json").read_text())


def t95(n: int) -> float:
    """Two-sided 95 % Student t quantile for n - 1 degrees of freedom (scipy, imported only here)."""
    from scipy import stats

    return float(stats.t.ppf(0.975, n - 1)) if n > 1 else math.inf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", default="0,1,2", help="comma-separated voronoi world seeds (default 0,1,2)")
    ap.add_argument("--steps", type=int, default=150, help="mission length in steps (default 150)")
    ap.add_argument("--time-scale", type=float, default=20.0, help="rehearsal speed-up (default 20, as rehearse)")
    ap.add_argument("--repeat-sim", action="store_true", help="also run the sim camera twice per world (noise)")
    ap.add_argument("--out", type=Path, help="keep the mission folders here (default: a temporary folder)")
    args = ap.parse_args()
    worlds = [int(w) for w in args.worlds.split(",") if w.strip()]
    root = args.out or Path(tempfile.mkdtemp(prefix="camera-sources-"))
    cameras = ["sim", "folder"] + (["sim-again"] if args.repeat_sim else [])
    runs = [(w, c) for w in worlds for c in cameras]
    rows: dict[tuple[int, str], dict] = {}
    for w, c in tqdm(runs, desc="rehearsals", unit="run"):
        rows[(w, c)] = rehearse(root / f"voronoi{w}-{c}", w, c.split("-")[0], args.steps, args.time_scale)
    print(f"{args.steps} steps at x{args.time_scale:g}, mission folders in {root}")
    print(f"{'world':>6} {'camera':>10} " + " ".join(f"{f:>22}" for f in FIELDS))
    for (w, c), s in rows.items():
        print(f"{w:>6} {c:>10} " + " ".join(f"{s[f]:>22.3f}" for f in FIELDS))
    for other in cameras[1:]:
        print(f"{other} - sim, paired over {len(worlds)} worlds (mean, 95 % t interval):")
        for f in FIELDS:
            d = np.array([rows[(w, other)][f] - rows[(w, "sim")][f] for w in worlds], dtype=float)
            half = t95(len(d)) * d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else math.inf
            print(f"  {f:>22}: {d.mean():+.3f}  [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
