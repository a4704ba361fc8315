"""What the benchmarks that run the study's own rollouts share: its Voronoi worlds in a named world regime.

``voronoi_study(args, n_maps, ...)`` is the :class:`sim.study.experiment.StudyConfig` of one trial per map,
underwater camera, from a benchmark's ``--periods``, ``--seed``, ``--selectors`` and ``--observation``
flags; a bad setting is a ConfigError naming it, before any work.
"""

from __future__ import annotations

REGIMES = {  # the world regime's StudyConfig settings
    "calibrated": dict(interest="khot:1", n_regions=100, smoothing_cells=1.0),
    "default": {},  # StudyConfig's: 30 regions, 3-cell mixing, interest U(0, 1) per topic
}


def voronoi_study(args, n_maps: int, regime: str = "calibrated", **settings):
    from corobot.sim.study.experiment import StudyConfig

    config = StudyConfig(
        experiments=("voronoi",),
        n_maps=n_maps,
        n_trials=1,
        periods=tuple(args.periods),
        seed=args.seed,
        selectors=tuple(args.selectors),
        observations=tuple(args.observation),
        camera="underwater",
        **REGIMES[regime],
        **settings,
    )
    config.validate()
    return config
