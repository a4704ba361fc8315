"""One observation mode of one study over a mode of another, on the same worlds and trial seeds.

Two ``corobot experiment`` folders that ran the same worlds (the same seed, world regime, map size and
steps; their study.json files are checked) but other settings -- say the vehicle's reward rules against the
paper's -- give, per selector and period, ``A:MODE`` over ``B:MODE``: the ratio of mean rewards with its
95 % CI over maps (linearised ratio estimator on per-map means, as every summary.md computes it) and the
paired difference in interesting cells per step on (map, trial, period), 95 % CI over maps. With one
folder, ``--within MODES`` prints regret − uniform per mode instead (the study must have run both).

    python benchmarks/compare_study_modes.py results/vehicle:learned results/paper:oracle
    python benchmarks/compare_study_modes.py results/with-prior:learned+prior results/vehicle:learned
    python benchmarks/compare_study_modes.py results/vehicle --within learned,seen,oracle
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from corobot.shared import jsonl
from corobot.sim.study import stats as S
from corobot.sim.study.experiment import observation_of
from corobot.sim.study.observation_summary import versus_mode

# study.json fields that decide the worlds and trial seeds: two folders compared must agree on them
WORLD_FIELDS = ("experiments", "seed", "map_size", "n_topics", "interest", "n_regions", "smoothing_cells", "n_steps")


def folder_mode(text: str) -> tuple[Path, str]:
    """'FOLDER:MODE' -> (folder, mode); the mode is after the last colon."""
    folder, sep, mode = text.rpartition(":")
    if not sep or not folder or not mode:
        raise argparse.ArgumentTypeError(f"expected FOLDER:MODE, got {text!r}")
    return Path(folder), mode


def load(folder: Path, label: str) -> tuple[dict, list[dict]]:
    """(study.json, its rollouts with each mode renamed 'label:mode'); SystemExit naming what is missing."""
    try:
        study = json.loads((folder / "study.json").read_text())
        records = jsonl.read(folder / "results.jsonl")
    except (OSError, ValueError) as e:
        raise SystemExit(f"compare_study_modes: {folder}: not a study folder ({e})") from None
    rollouts = [dict(r, observation=f"{label}:{observation_of(r)}") for r in records if r.get("kind") == "rollout"]
    return study, rollouts


def check_same_worlds(a: dict, b: dict, names: tuple[str, str]) -> None:
    differ = [f for f in WORLD_FIELDS if a.get(f) != b.get(f)]
    if differ:
        raise SystemExit(
            f"compare_study_modes: {names[0]} and {names[1]} ran other worlds: "
            + ", ".join(f"{f} {a.get(f)!r} vs {b.get(f)!r}" for f in differ)
        )


def cells(records: list[dict]) -> list[tuple[str, float]]:
    return sorted({(r["selector"], float(r["period"])) for r in records}, key=lambda c: (c[0] != "regret", c))


def across(spec_a: tuple[Path, str], spec_b: tuple[Path, str]) -> None:
    (fa, ma), (fb, mb) = spec_a, spec_b
    sa, ra = load(fa, "A")
    sb, rb = load(fb, "B")
    check_same_worlds(sa, sb, (str(fa), str(fb)))
    a, b = f"A:{ma}", f"B:{mb}"
    records = [r for r in ra if r["observation"] == a] + [r for r in rb if r["observation"] == b]
    if not any(r["observation"] == a for r in records) or not any(r["observation"] == b for r in records):
        raise SystemExit(f"compare_study_modes: no {ma} rollouts in {fa}, or no {mb} rollouts in {fb}")
    print(f"A = {fa} ({ma}), B = {fb} ({mb}); reward in interesting cells per step, 95 % CI over maps")
    print("| selector | period | A | B | A / B | A − B, paired |")
    print("|---|---:|---:|---:|---:|---:|")
    experiment = records[0]["experiment"]
    for selector, period in cells(records):
        means = [
            S.per_map_means(
                [r for r in records if r["observation"] == m], "rollout", experiment=experiment, selector=selector,
                period=period,
            )
            for m in (a, b)
        ]  # fmt: skip
        shared = sorted(set(means[0]) & set(means[1]))
        if not shared:
            continue
        ratio = S.ratio_gain(means[0], means[1])  # gain = ratio - 1, over the maps both ran
        diff = versus_mode(records, experiment, selector, a, b).get(period, S.EMPTY)
        print(
            f"| {selector} | {period:g} | {sum(means[0][m] for m in shared) / len(shared):.3f} "
            f"| {sum(means[1][m] for m in shared) / len(shared):.3f} | {ratio.gain + 1:.3f} ± {ratio.ci95:.3f} "
            f"| {diff.mean:+.4f} ± {diff.ci95:.4f} |"
        )


def within(folder: Path, modes: tuple[str, ...]) -> None:
    _, records = load(folder, "A")
    experiment = records[0]["experiment"] if records else "voronoi"
    print(f"{folder}: regret − uniform, paired on (map, trial, period), 95 % CI over maps")
    for mode in modes:
        mine = [r for r in records if r["observation"] == f"A:{mode}"]
        if not mine:
            raise SystemExit(f"compare_study_modes: no {mode} rollouts in {folder}")
        by_period = S.paired(mine, experiment, "regret", "uniform")
        print(f"  {mode:14s} " + " | ".join(f"{p:g}: {e.mean:+.4f} ± {e.ci95:.4f}" for p, e in by_period.items()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("specs", nargs="+", help="FOLDER:MODE FOLDER:MODE (the first over the second), or FOLDER --within")
    p.add_argument(
        "--within",
        type=lambda t: tuple(m for m in t.split(",") if m),
        default=None,
        metavar="MODES",
        help="comma list of modes: regret − uniform in each, in the one study folder given",
    )
    args = p.parse_args(argv)
    if args.within:
        if len(args.specs) != 1:
            p.error("--within takes one study folder")
        within(Path(args.specs[0]), args.within)
        return 0
    if len(args.specs) != 2:
        p.error("give two FOLDER:MODE, or one folder with --within")
    try:
        specs = [folder_mode(t) for t in args.specs]
    except argparse.ArgumentTypeError as e:
        p.error(str(e))
    across(*specs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
