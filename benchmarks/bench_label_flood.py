"""Issue 17's forged-label flood against the relay: genuine labels applied, with and without the flood.

    python benchmarks/bench_label_flood.py                      # whoi-psk5, 80 steps at x20, 200 labels/s
    python benchmarks/bench_label_flood.py --steps 150 --rate-hz 200 --preset whoi-psk5

Runs the fault matrix's rehearsal (tests/harness/faults.py: the four OS processes from ``corobot rehearse``'s
command lines) twice with the same seed: a baseline, then with an attacker on the topside network publishing
wrongly keyed labels on ``topside/out/label`` at ``--rate-hz`` (wall) for the whole mission. The relay holds
the mission key, as ``corobot rehearse`` gives it (``corobot link --key``): it drops the forgeries before they
are queued. The third run takes the key away from the relay: it queues and transmits the forgeries; the
vehicle refuses them, but they take the label queue's places and airtime (and starved the station's first
heartbeat: the vehicle never learned the run). Prints, per run: labels the station sent, labels applied
onboard, the ratio to the baseline (issue 17's target: >= 90 % with the default settings), forged labels
published, and the vehicle's refusals.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.harness.faults import Row, Settings, run_row  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=80, help="mission steps per run")
    p.add_argument("--preset", default="whoi-psk5", help="link preset")
    p.add_argument("--time-scale", type=float, default=20.0, help="mission seconds per wall second")
    p.add_argument("--rate-hz", type=float, default=200.0, help="forged labels per wall second")
    p.add_argument("--out", type=Path, help="keep the mission folders here (default: a temporary folder)")
    args = p.parse_args(argv)
    settings = Settings(steps=args.steps, preset=args.preset, time_scale=args.time_scale)
    root = args.out or Path(tempfile.mkdtemp(prefix="bench-label-flood-"))
    rows = []
    runs = (
        ("baseline", 0.0, True),
        (f"flood {args.rate_hz:g}/s", args.rate_hz, True),
        ("flood, keyless relay", args.rate_hz, False),
    )
    for i, (name, hz, keyed) in enumerate(runs):
        r = run_row(Row(name, label_flood_hz=hz, relay_key=keyed), settings, root / f"run{i}", log=print)
        rows.append((name, r))
        print(
            f"{name}: labels sent {r['labels_sent']}, applied {r['labels_applied']}, forged published "
            f"{r['label_flood']}, vehicle refused {r['refused_by_receiver']['vehicle']}, "
            f"complete {r['mission_complete']}, problems {r['problems']}"
        )
    base = rows[0][1]["labels_applied"] or 1
    print(f"\n{args.preset}, {args.steps} steps at x{args.time_scale:g} (mission folders in {root})")
    print(f"{'run':<20} {'sent':>5} {'applied':>8} {'of baseline':>12} {'forged':>7}")
    for name, r in rows:
        print(
            f"{name:<20} {r['labels_sent']:>5} {r['labels_applied']:>8} {r['labels_applied'] / base:>11.0%} "
            f"{r['label_flood']:>7}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
