"""Forked rollouts share one observation model while they fly the same path (sim.study.shared_observation):
their results equal separate run_mission calls field for field, the model really runs once per shared step,
and a view refuses an observation out of lockstep."""

import dataclasses

import numpy as np
import pytest

from corobot.sim.study.rollout import MissionConfig, run_mission, run_missions
from corobot.sim.study.shared_observation import ObservationView, SharedObservation
from corobot.sim.world.maps import make_world, voronoi_topic_map
from corobot.vehicle.executive import ExecutiveConfig
from corobot.vehicle.observation import LearnedObservationModel, OracleObservationModel, SeenObservationModel
from corobot.vehicle.planner import PlannerConfig
from corobot.vehicle.spatial import SpatialConfig
from tests.unit.test_shared_prefix import assert_same


@pytest.fixture(scope="module")
def world():
    return make_world(voronoi_topic_map(3, size=(40, 40), n_topics=4), seed=3)


def configs(
    observation, *, period=4, steps=60, explore_sd=0.0, selectors=("regret", "uniform", "entropy"), predictor="kernel"
):
    planner = PlannerConfig(explore_sd=explore_sd)
    return {
        s: MissionConfig(
            n_steps=steps,
            labelling_period_steps=float(period),
            observation=observation,
            executive=ExecutiveConfig(selector=s, planner=planner),
            spatial=SpatialConfig(predictor=predictor, reach_cells=5.0),
        )
        for s in selectors
    }


@pytest.mark.parametrize(
    "observation, explore_sd, predictor",
    [
        ("learned", 0.0, "kernel"),
        ("learned+prior", 0.0, "kernel"),
        ("seen", 0.0, "kernel"),
        ("learned", 1.0, "kernel"),
        ("seen", 1.0, "kernel"),
        ("seen", 0.0, "nearest"),
        ("learned", 0.0, "nearest"),
    ],
)
def test_shared_model_rollouts_equal_separate_ones(world, observation, explore_sd, predictor, monkeypatch):
    """Long enough that the selectors' paths part (each then goes on with its own copy of the model)."""
    cfgs = configs(observation, explore_sd=explore_sd, predictor=predictor)
    z, interest = world.topic_map.z, world.interest
    calls = []
    for cls in (LearnedObservationModel, SeenObservationModel):

        def counted(self, cell, image, _f=cls.observe):
            calls.append(cell)
            return _f(self, cell, image)

        monkeypatch.setattr(cls, "observe", counted)
    shared = run_missions(z, interest, cfgs, trial_seed=7)
    n_shared_calls = len(calls)
    monkeypatch.undo()
    alone = {name: run_mission(z, interest, c, trial_seed=7) for name, c in cfgs.items()}
    for name in cfgs:
        assert_same(shared[name], alone[name], own_utilities=name == next(iter(cfgs)))
    paths = [r.path for r in alone.values()]
    assert any(not np.array_equal(paths[0], p) for p in paths[1:]), "the paths should part in this test"
    # the model ran once per step of each distinct path prefix, not once per rollout and step
    prefixes = {tuple(map(tuple, p[: t + 1])) for p in paths for t in range(len(p))}
    assert n_shared_calls == len(prefixes) < sum(len(p) for p in paths)


def test_a_view_refuses_an_observation_out_of_lockstep():
    z = np.full((4, 4, 2), 0.5)
    shared = SharedObservation(OracleObservationModel(z), 0)
    a, b = ObservationView(shared), ObservationView(shared)
    image = np.zeros((8, 8, 3), np.uint8)
    a.observe((1, 1), image)
    with pytest.raises(RuntimeError):
        b.observe((1, 2), image)  # the same step at another cell
    with pytest.raises(RuntimeError):
        b.observe((1, 1), image + 1)  # or with another image
    b.observe((1, 1), image)
    a.observe((2, 2), image)
    a.observe((2, 3), image)
    with pytest.raises(RuntimeError):
        b.observe((2, 2), image)  # two steps behind
    with pytest.raises(RuntimeError):
        b.detach()  # only between steps, level with the model
    assert a.shape == (4, 4) and a.version == 0  # everything else is the model's


def test_detach_copies_the_model_as_it_stands():
    model = LearnedObservationModel((6, 6))
    shared = SharedObservation(model, 0)
    a, b = ObservationView(shared), ObservationView(shared)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    a.observe((1, 1), image)
    b.observe((1, 1), image)
    b.detach()
    before = b.predict_map().copy()
    a.observe((2, 2), rng.integers(0, 256, (32, 32, 3), dtype=np.uint8))
    np.testing.assert_array_equal(b.predict_map(), before)  # a's step did not reach b's copy
    assert a.shared.model is model and b.shared.model is not model
    assert dataclasses.is_dataclass(model.perception.config)


@pytest.mark.parametrize("observation", ["learned", "seen"])
def test_periods_in_lockstep_share_the_model_and_equal_separate_rollouts(world, observation, monkeypatch):
    """run_mission_groups: one group per period, all on one model until their paths part."""
    from corobot.sim.study.rollout import run_mission_groups

    groups = [configs(observation, period=p, steps=48, selectors=("regret", "uniform")) for p in (2, 6, 40)]
    z, interest = world.topic_map.z, world.interest
    calls = []
    cls = LearnedObservationModel if observation == "learned" else SeenObservationModel

    def counted(self, cell, image, _f=cls.observe):
        calls.append(cell)
        return _f(self, cell, image)

    monkeypatch.setattr(cls, "observe", counted)
    together = run_mission_groups(z, interest, groups, trial_seed=5)
    monkeypatch.undo()
    paths = []
    for cfgs, results in zip(groups, together):
        assert list(results) == list(cfgs)
        for name, c in cfgs.items():
            alone = run_mission(z, interest, c, trial_seed=5)
            assert_same(results[name], alone, own_utilities=name == "regret")
            paths.append(alone.path)
    prefixes = {tuple(map(tuple, p[: t + 1])) for p in paths for t in range(len(p))}
    assert len(calls) == len(prefixes) < sum(len(p) for p in paths)
