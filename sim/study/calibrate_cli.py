"""Calibration: which world regime reproduces the paper's lawnmower gains?

``corobot calibrate``: the command line of :mod:`sim.study.calibrate` (the
grid, the table, the files and the figures are there; argparse is only here).
Each flag overrides one field of :class:`sim.study.calibrate.CalibrationConfig`;
the config is validated before anything runs, so a bad value is one line
naming the flag or field. Rerunning with the same ``--out`` resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from corobot.shared.cli_support import comma_list, ensure_dir, positive_float, positive_int
from corobot.shared.errors import ConfigError
from corobot.shared.logs import setup_logging
from corobot.sim.study.calibrate import MIN_LABELS, CalibrationConfig, run_calibration, text_table, verdict_text


def add_arguments(p: argparse.ArgumentParser) -> None:
    from corobot.sim.world.maps import PRIOR_HELP

    d = CalibrationConfig()
    p.add_argument(
        "--out",
        type=Path,
        default=Path("results/calibration"),
        help="output folder (results, table, figures); rerunning resumes (default: results/calibration)",
    )
    p.add_argument(
        "--interest",
        nargs="+",
        default=None,
        metavar="PRIOR",
        help=f"interest priors to sweep, space-separated (default: {' '.join(d.interests)}); each one of: {PRIOR_HELP}",
    )
    p.add_argument(
        "--regions",
        type=comma_list(positive_int),
        default=None,
        help=f"Voronoi region counts to sweep, comma list (default: {','.join(map(str, d.regions))})",
    )
    p.add_argument(
        "--smoothing-cells",
        type=comma_list(positive_float),
        default=None,
        metavar="CELLS",
        help=f"mixing widths to sweep, in cells, comma list (default: {','.join(f'{s:g}' for s in d.smoothing)})",
    )
    p.add_argument("--maps", type=positive_int, default=None, help=f"maps per regime (default: {d.n_maps})")
    p.add_argument("--trials", type=positive_int, default=None, help=f"trials per map (default: {d.n_trials})")
    p.add_argument("--topics", type=positive_int, default=None, help=f"topics of every map (default: {d.n_topics})")
    p.add_argument("--steps", type=positive_int, default=None, help=f"mission length in steps (default: {d.n_steps})")
    p.add_argument("--map-size", type=positive_int, default=None, help=f"map side in cells (default: {d.map_size})")
    p.add_argument(
        "--periods",
        type=comma_list(positive_float),
        default=None,
        metavar="HIGH,LOW",
        help=f"the two labelling periods compared with the paper's figures: highest and lowest bandwidth "
        f"(default: {d.high_period:g},{d.low():g}: the longest period of the study's where at "
        f"least {MIN_LABELS} labels arrive in --steps; a low period where fewer do is refused)",
    )
    p.add_argument("--seed", type=int, default=None, help=f"study seed of every regime (default: {d.seed})")
    p.add_argument("--workers", type=positive_int, default=None, help="worker processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the units on a Dask cluster: 'local' or a scheduler address (as corobot experiment)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when not a terminal)")


def config_from_args(args: argparse.Namespace) -> CalibrationConfig:
    """The CalibrationConfig of the command line, validated (ConfigError naming the flag or field)."""
    overrides = {
        "interests": tuple(args.interest) if args.interest else None,
        "regions": args.regions,
        "smoothing": args.smoothing_cells,
        "n_maps": args.maps,
        "n_trials": args.trials,
        "n_topics": args.topics,
        "n_steps": args.steps,
        "map_size": args.map_size,
        "seed": args.seed,
    }
    if args.periods is not None:
        if len(args.periods) != 2:
            raise ConfigError("--periods", f"expected HIGH,LOW (two periods), got {len(args.periods)}")
        overrides.update(high_period=float(args.periods[0]), low_period=float(args.periods[1]))
    config = dataclasses.replace(CalibrationConfig(), **{k: v for k, v in overrides.items() if v is not None})
    config.validate()
    return config


def run(args: argparse.Namespace) -> int:
    setup_logging("WARNING")
    config = config_from_args(args)
    out = ensure_dir(args.out, "--out")
    n = len(config.regimes())
    print(
        f"calibration: {n} regimes x {config.n_maps} maps x {config.n_trials} trials x 2 periods "
        f"({config.high_period:g}, {config.low():g}) = {2 * n * config.n_maps * config.n_trials} rollouts "
        f"of {config.n_steps} steps -> {out}",
        flush=True,
    )
    rows = run_calibration(config, out, workers=args.workers, progress=not args.no_progress, scheduler=args.scheduler)
    print()
    print(text_table(config, rows))
    print()
    for line in verdict_text(config, rows):
        print(line)
    for name in ("calibration.csv", "calibration.json", "calibration_surface.png", "calibration_gains.png"):
        print(f"wrote {out / name}")
    return 0
