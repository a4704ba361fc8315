"""Image operator vs oracle, from two study folders run with the same protocol but ``--operator``.

``python benchmarks/compare_study_operators.py IMAGE_STUDY ORACLE_STUDY`` prints, per (period, selector):
the image operator's label accuracy (labels that agree with the interest map R(x), pooled, with a 95 %
Wilson interval, and how many of the wrong ones said "interesting"), the mean reward rate and map
cross-entropy under each operator, and their paired difference (image - oracle) over the (map, trial)
pairs both studies ran -- common random numbers: the
same seed gives both studies the same worlds, starts and planner streams, so only the labels differ.
The interval of a paired difference is mean +/- 1.96 standard errors over the pairs (few pairs: read it
as a rough guide).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corobot.sim.study.experiment import load_study  # noqa: E402


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return ((centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n))


def paired(diffs: list[float]) -> str:
    n = len(diffs)
    if n == 0:
        return "-"
    mean = sum(diffs) / n
    sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1)) if n > 1 else math.nan
    return f"{mean:+.4f} [{mean - 1.96 * sd / math.sqrt(n):+.4f}, {mean + 1.96 * sd / math.sqrt(n):+.4f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("image", type=Path, help="study folder run with --operator image")
    parser.add_argument("oracle", type=Path, help="study folder with the same protocol and the oracle operator")
    args = parser.parse_args(argv)
    proto_i, rec_i, _ = load_study(args.image)
    proto_o, rec_o, _ = load_study(args.oracle)
    differ = [
        k for k in proto_i if k not in ("operator", "provenance", "resumed_with") and proto_i.get(k) != proto_o.get(k)
    ]
    if differ:
        print(f"the two studies differ in more than the operator: {', '.join(differ)}", file=sys.stderr)
        return 2
    key = lambda r: (r["experiment"], r["map"], r["trial"], r["selector"], r["period"], r.get("preset"))  # noqa: E731
    oracle = {key(r): r for r in rec_o if r["kind"] == "rollout"}
    rows: dict[tuple, list[tuple[dict, dict]]] = {}
    for r in rec_i:
        if r["kind"] == "rollout" and key(r) in oracle:
            rows.setdefault((r["experiment"], r["period"], r["selector"]), []).append((r, oracle[key(r)]))
    print(
        f"{len(rec_i)} / {len(rec_o)} records; pairs per row = (map, trial) both ran; protocol: "
        f"{proto_i.get('n_maps')} maps x {proto_i.get('n_trials')} trials, {proto_i.get('n_steps')} steps, "
        f"interest {proto_i.get('interest')}, {proto_i.get('n_regions')} regions, smoothing "
        f"{proto_i.get('smoothing_cells')}, camera {proto_i.get('camera')}, thumbnails "
        f"{proto_i.get('thumbnail_bytes')} B from {proto_i.get('operator_px')} px, seed {proto_i.get('seed')}\n"
    )
    print(
        "| experiment | period | selector | pairs | label accuracy [95 %] | reward rate oracle / image | "
        "paired reward diff (image - oracle) [95 %] | cross-entropy oracle / image | paired CE diff |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for (exp, period, sel), pairs in sorted(rows.items()):
        k = sum(i["n_labels_true"] for i, _ in pairs)
        n = sum(i["n_labels"] for i, _ in pairs)
        lo, hi = wilson(k, n)
        acc = f"{k / n:.3f} [{lo:.2f}, {hi:.2f}] of {n}" if n else "no labels"
        if n and all("n_labels_false_yes" in i for i, _ in pairs):  # records from before it lack the split
            fy = sum(i["n_labels_false_yes"] for i, _ in pairs)
            acc += f" ({fy} false yes, {n - k - fy} false no)"
        mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
        rr = f"{mean([o['reward_rate'] for _, o in pairs]):.4f} / {mean([i['reward_rate'] for i, _ in pairs]):.4f}"
        ce = f"{mean([o['cross_entropy'] for _, o in pairs]):.3f} / {mean([i['cross_entropy'] for i, _ in pairs]):.3f}"
        print(
            f"| {exp} | {period:g} | {sel} | {len(pairs)} | {acc} | {rr} | "
            f"{paired([i['reward_rate'] - o['reward_rate'] for i, o in pairs])} | {ce} | "
            f"{paired([i['cross_entropy'] - o['cross_entropy'] for i, o in pairs])} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
