"""Issue 8's fault matrix: every row a short rehearsal (four OS processes) with one fault, printed as a table.

    python benchmarks/fault_matrix.py --steps 70 --preset lan --time-scale 40
    python benchmarks/fault_matrix.py --rows "kill -9 vehicle,blackout" --keep runs/faults

Rows (tests/harness/faults.py, ``matrix``): kill -9 of each of the four processes (restarted with its own command
line and data folder), a link blackout, a garbage flood of each Zenoh network, forged labels, forged
commands, forged label requests, replayed labels, replayed commands, and MAVLink garbage at 300
datagrams/s to the vehicle's MAVLink port. Every row must hold: the mission completes, 0 labels lost,
0 applied twice, every forgery and replay refused (and none took effect), no false HOLD. Definitions in
tests/harness/faults.py's docstring. Exit status 0 if every row holds, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.harness.faults import Settings, matrix, run_row  # noqa: E402

COLUMNS = [
    ("row", "row", 30),
    ("complete", "mission_complete", 8),
    ("steps", "steps", 5),
    ("sent", "labels_sent", 4),
    ("applied", "labels_applied", 7),
    ("lost", "labels_lost", 4),
    ("twice", "applied_twice", 5),
    ("in flight", "labels_in_flight", 9),
    ("injected", "injected", 8),
    ("refused", "refused", 7),
    ("false HOLDs", "false_holds", 11),
    ("wall s", "wall_s", 6),
    ("ok", "ok", 3),
]


def cell(row: dict, key: str) -> str:
    value = row.get(key)
    if key in ("mission_complete", "ok"):
        return "yes" if value else "NO"
    if key == "refused" and row.get("row", "").startswith("MAVLink"):
        return "n/a"  # BAD_DATA is counted per parse, not per datagram (the vehicle log has the count)
    return str(value)


def table(rows: list[dict]) -> str:
    head = " | ".join(f"{title:<{w}}" for title, _, w in COLUMNS)
    lines = [head, "-|-".join("-" * w for _, _, w in COLUMNS)]
    for r in rows:
        lines.append(" | ".join(f"{cell(r, key):<{w}}" for _, key, w in COLUMNS))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=70, help="mission length of every row (default 70)")
    p.add_argument("--preset", default="lan", help="link preset (default lan)")
    p.add_argument("--time-scale", type=float, default=40.0, help="every process K times real time (default 40)")
    p.add_argument("--observation", default="oracle", help="the vehicle's observation mode (default oracle)")
    p.add_argument("--rows", help="comma-separated row names to run (default: all)")
    p.add_argument("--keep", type=Path, help="keep the mission folders here (default: a temporary folder)")
    p.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = p.parse_args(argv)
    rows = matrix(args.steps)
    if args.rows:
        wanted = [w.strip() for w in args.rows.split(",")]
        unknown = set(wanted) - {r.name for r in rows}
        if unknown:
            p.error(f"unknown rows {sorted(unknown)}; known: {', '.join(r.name for r in rows)}")
        rows = [r for r in rows if r.name in wanted]
    settings = Settings(steps=args.steps, preset=args.preset, time_scale=args.time_scale, observation=args.observation)
    base = args.keep or Path(tempfile.mkdtemp(prefix="fault-matrix-"))
    results = []
    t0 = time.monotonic()
    for i, row in enumerate(rows, 1):
        out = base / row.name.replace(" ", "-").replace("/", "")
        if out.exists():
            out = base / f"{out.name}-{int(time.time())}"
        print(f"[{i}/{len(rows)}] {row.name} ...", flush=True)
        r = run_row(row, settings, out)
        results.append(r)
        print(
            f"[{i}/{len(rows)}] {row.name}: {'ok' if r['ok'] else 'FAILED'} in {r['wall_s']:.0f} s "
            f"(steps {r['steps']}, labels {r['labels_sent']} sent / {r['labels_applied']} applied / "
            f"{r['labels_lost']} lost / {r['applied_twice']} twice, injected {r['injected']}, refused "
            f"{r['refused']}, false HOLDs {r['false_holds']})" + ("" if r["ok"] else f": {'; '.join(r['problems'])}"),
            flush=True,
        )
    print()
    print(
        f"fault matrix: {args.steps} steps, preset {args.preset}, x{args.time_scale:g}, "
        f"observation {args.observation}, operator oracle; {time.monotonic() - t0:.0f} s; folders in {base}"
    )
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2, default=str) + "\n")
    return 0 if all(r["ok"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
