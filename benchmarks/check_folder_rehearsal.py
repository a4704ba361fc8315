"""Where a folder rehearsal's images were placed, against the simulator's ground truth.

    .venv/bin/python benchmarks/check_folder_rehearsal.py [--steps 60] [--time-scale 20] [--out DIR]

Runs ``corobot rehearse --camera-source folder`` (the simulator writes EXIF-timed stills, ``corobot
camera folder:`` serves them, the vehicle places each from its pose history), then reads the
mission folder: for every observation the vehicle stored, the still's true pose (``stills-truth.jsonl``,
written by the simulator) beside the placed one. Prints how many landed in the true cell, the
position error (median, p90, max), its component along the vehicle's heading (a timing bias shows
there: ahead = the image was taken to be later than it was), and the refusals. With ``--out`` of an
existing mission folder and ``--no-run``, only the analysis.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--time-scale", type=float, default=20.0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--no-run", action="store_true", help="only analyse --out")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="folder-rehearsal-")) / "mission"
    if not args.no_run:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "corobot",
                "rehearse",
                "--camera-source",
                "folder",
                "--steps",
                str(args.steps),
                "--time-scale",
                str(args.time_scale),
                "--out",
                str(out),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        print(
            "\n".join(
                line
                for line in proc.stdout.splitlines()
                if "steps:" in line or "labels:" in line or "exit codes" in line
            )
        )
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            return 1
    from corobot.sim.rehearsal.placement import camera_placement

    a = camera_placement(out)
    e, al = a["error_m"], a["along_m"]
    print(
        f"{a['observed']} images observed, {a['in_true_cell']} in the true 2 m cell "
        f"({a['in_true_cell'] / max(1, a['observed']):.1%}); position error median {np.median(e):.2f} m, "
        f"p90 {np.percentile(e, 90):.2f} m, max {e.max():.2f} m; along the heading median {np.median(al):+.2f} m"
    )
    from corobot.sim.rehearsal.report import process_counters

    for name in ("vehicle", "camera"):  # their counters files (shared/counters_file.py)
        c = process_counters(out).get(name)
        if c is not None:
            print(f"{name}: refused {c['refused']}, dropped {c['dropped']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
