"""What the benchmarks that run the study's own rollouts share: its Voronoi worlds in a named world regime.

``voronoi_study(args, n_maps, ...)`` is the :class:`sim.study.experiment.StudyConfig` of one trial per map,
underwater camera, from a benchmark's ``--periods``, ``--seed``, ``--selectors`` and ``--observation``
flags; a bad setting is a ConfigError naming it, before any work. ``unit_results(config, m, observation)``
runs trial 0 of map ``m`` in one mode as a study worker does, with an optional MissionConfig per rollout;
``paired(d)`` is a paired difference's mean and 95 % CI over maps, as the benchmarks print it;
``perception_overrides(items)`` reads ``--set FIELD=VALUE`` flags into PerceptionConfig changes;
``vehicle_reward()`` is the reward settings the vehicle flies, as StudyConfig fields.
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


def vehicle_reward() -> dict:
    """The StudyConfig reward settings the vehicle flies: its one-class rule (every mode) and its C (the
    study applies ``reward_C`` to the learned modes only, so the oracle keeps the paper's C)."""
    from corobot.vehicle.node import LEARNED_REWARD_C, VehicleNodeConfig

    return dict(reward_one_class=VehicleNodeConfig().reward_one_class, reward_C=LEARNED_REWARD_C)


def perception_overrides(items: list[str]) -> dict:
    """``FIELD=VALUE`` items -> PerceptionConfig changes, typed as the field's default; ValueError (or the
    config's ConfigError, naming the field) for a bad one, before any work."""
    import dataclasses

    from corobot.vehicle.perception import PerceptionConfig

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in {f.name for f in dataclasses.fields(PerceptionConfig)}:
            raise ValueError(f"--set {item!r}: not FIELD=VALUE of a PerceptionConfig field")
        kind = type(getattr(PerceptionConfig(), name))
        try:
            out[name] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: {name} takes a {kind.__name__}") from None
    dataclasses.replace(PerceptionConfig(), **out).validate()
    return out


def paired(d) -> str:
    """``mean ± 95 % CI`` of per-map paired differences ``d`` (a normal interval over maps)."""
    import numpy as np

    d = np.asarray(d, dtype=float)
    ci = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
    return f"{d.mean():+.4f} ± {ci:.4f}"


def unit_results(config, m: int, observation: str, mission=None) -> list[dict]:
    """Trial 0 of map ``m`` in one observation mode, as a study worker runs it (one BLAS thread, the unit's
    camera and operator, every period's selectors in one lockstep call): per period {selector: MissionResult}.
    ``mission(selector, period)`` builds a rollout's MissionConfig (default: the study's own)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from corobot.sim.study.experiment import build_world, mission_config, trial_seed, unit_camera, unit_operator
    from corobot.sim.study.rollout import run_mission_groups

    mission = mission or (lambda s, p: mission_config(config, s, p, None, observation))
    topic_map, world = build_world(config, "voronoi", m)
    seed = trial_seed(config, "voronoi", m, 0)
    tiles = unit_camera(config, topic_map, seed, "voronoi") if observation.startswith("learned") else None
    return run_mission_groups(
        topic_map.z,
        world.interest,
        [{s: mission(s, p) for s in config.selectors} for p in config.periods],
        trial_seed=seed,
        camera=tiles() if tiles else None,
        operator=unit_operator(config, topic_map, world, seed),
    )
