"""Shared prefix: run_missions (selectors run as one until a selection has two candidates, then forked)
equals one run_mission call per selector, field for field; it forks exactly where that happens; and the
study's unit records are those of the per-rollout loop."""

import dataclasses
import math

import numpy as np
import pytest

from corobot.sim.study.experiment import StudyConfig, run_unit
from corobot.sim.study.rollout import MissionConfig, run_mission, run_missions
from corobot.sim.world.maps import make_world, voronoi_topic_map
from corobot.vehicle.executive import Executive, ExecutiveConfig, ImageObservation, LabelEvent, StepInput
from corobot.vehicle.observation import make_observation_model
from corobot.vehicle.reward import RewardModel
from corobot.vehicle.selectors import SELECTORS, QueryContext, query

SELECTORS_ALL = tuple(SELECTORS)


@pytest.fixture(scope="module")
def world():
    return make_world(voronoi_topic_map(3, size=(40, 40), n_topics=4), seed=3)


def configs(period, *, selectors=SELECTORS_ALL, steps=60, executive=None, **kw):
    return {
        s: MissionConfig(
            n_steps=steps,
            labelling_period_steps=float(period),
            executive=ExecutiveConfig(selector=s, **(executive or {})),
            **kw,
        )
        for s in selectors
    }


def assert_same(shared, alone, *, own_utilities):
    """Every field equal (arrays bit for bit); query utilities equal where computed, NaN in the prefix."""
    for f in ("reward_rate", "interesting_visited", "cross_entropy", "n_queries", "n_labels", "ami_visited", "ami_map"):
        assert getattr(shared, f) == getattr(alone, f), f
    np.testing.assert_array_equal(shared.path, alone.path)
    assert shared.reward_map.tobytes() == alone.reward_map.tobytes()
    assert [q[:2] for q in shared.queries] == [q[:2] for q in alone.queries]
    for (t, _, u_shared), (_, _, u_alone) in zip(shared.queries, alone.queries):
        if t < shared.shared_steps and not own_utilities:
            assert math.isnan(u_shared)
        else:
            assert u_shared == u_alone or (math.isnan(u_shared) and math.isnan(u_alone))


def check_oracle(world, cfgs, *, seed, expect_shared_steps):
    z, interest = world.topic_map.z, world.interest
    shared = run_missions(z, interest, cfgs, trial_seed=seed)
    assert list(shared) == list(cfgs)
    prefix = "random" if "random" in cfgs else next(iter(cfgs))
    for name, config in cfgs.items():
        alone = run_mission(z, interest, config, trial_seed=seed)
        assert shared[name].shared_steps == expect_shared_steps, name
        assert_same(shared[name], alone, own_utilities=name == prefix)
    return shared


@pytest.mark.parametrize("period, fork", [(1, None), (2, 2), (5, 5), (12.5, 13), (80, None), (320, None)])
def test_shared_prefix_equals_separate_runs_and_forks_at_the_first_real_choice(world, period, fork):
    """A label arrives P steps after its request: at step ceil(P) the slot reopens with ceil(P) images to
    choose from (the first choice when P > 1); period 1 offers only the newest image every time, and a
    period past n_steps (80 > 60 here, 320) never brings a label back."""
    steps = 60
    shared = check_oracle(
        world, configs(period, steps=steps), seed=4, expect_shared_steps=steps if fork is None else fork
    )
    if fork is not None:  # the selectors did choose differently afterwards (else the test shows nothing)
        assert len({tuple(r.path.reshape(-1)) for r in shared.values()}) > 1


def test_without_random_the_prefix_runs_under_the_first_selector(world):
    check_oracle(world, configs(5, selectors=("regret", "uniform", "entropy")), seed=5, expect_shared_steps=5)


def test_two_request_slots_fork_where_a_slot_opens_on_two_images(world):
    """max_pending_queries 2: requests at steps 0 and 1 (one image each); the label of image 0 comes
    back at step 5, with images 2..5 unlabelled."""
    check_oracle(world, configs(5, executive=dict(max_pending_queries=2)), seed=6, expect_shared_steps=5)


@pytest.mark.parametrize("observation", ["learned", "learned+prior"])
def test_learned_modes_fork_exactly(world, observation):
    """Perception model and camera carry state: the fork copies them with the rest."""
    check_oracle(world, configs(4, steps=24, observation=observation), seed=7, expect_shared_steps=4)


def test_link_labelling_runs_each_selector_alone(world):
    cfgs = {
        s: MissionConfig(n_steps=20, labelling="link", link_preset="whoi-fsk0", executive=ExecutiveConfig(selector=s))
        for s in ("uniform", "entropy")
    }
    shared = run_missions(world.topic_map.z, world.interest, cfgs, trial_seed=8)
    for name, config in cfgs.items():
        alone = run_mission(world.topic_map.z, world.interest, config, trial_seed=8)
        assert shared[name].shared_steps == 0
        assert_same(shared[name], alone, own_utilities=True)


def test_configs_must_differ_only_in_the_selector(world):
    z, interest = world.topic_map.z, world.interest
    bad = configs(5, selectors=("uniform", "entropy"))
    bad["entropy"] = dataclasses.replace(bad["entropy"], n_steps=61)
    with pytest.raises(ValueError, match="more than the selector"):
        run_missions(z, interest, bad, trial_seed=0)
    bad = configs(5, selectors=("uniform", "entropy"))
    bad["uniform"] = dataclasses.replace(bad["uniform"], executive=ExecutiveConfig(selector="uniform", reward_C=2.0))
    with pytest.raises(ValueError, match="more than the selector"):
        run_missions(z, interest, bad, trial_seed=0)
    with pytest.raises(ValueError, match="runs selector"):
        run_missions(z, interest, {"regret": configs(5, selectors=("uniform",))["uniform"]}, trial_seed=0)


def test_only_the_random_selector_uses_the_rng():
    """The sharing relies on it: every other selector leaves the generator it is given untouched."""
    rng = np.random.default_rng(0)
    model = RewardModel().fit(rng.dirichlet(np.ones(4), 6), np.r_[0, 1, 0, 1, 1, 0].astype(float))
    obs = make_observation_model("oracle", (10, 10), topic_z=rng.dirichlet(np.ones(4), (10, 10)))
    exe = Executive(ExecutiveConfig(), obs)
    plan = exe.plan_step(StepInput(now_s=0.0, position=(5.0, 5.0), heading_rad=0.0))
    context = QueryContext(
        candidate_z=rng.dirichlet(np.ones(4), 3),
        model=model,
        map_z=obs.predict_map(),
        trajectories=plan.trajectories,
        best=plan.best,
    )
    for name, cls in SELECTORS.items():
        gen = np.random.default_rng(1)
        before = gen.bit_generator.state
        query(cls(), context, gen)
        assert (gen.bit_generator.state != before) == cls.uses_rng, name


def test_selection_candidates_counts_what_a_selection_would_choose_among():
    obs = make_observation_model("oracle", (10, 10), topic_z=np.full((10, 10, 2), 0.5))
    exe = Executive(ExecutiveConfig(max_pending_queries=1), obs)

    def step(t, **kw):
        inp = StepInput(
            now_s=float(t),
            position=(5.0, 5.0),
            heading_rad=0.0,
            observation=ImageObservation(image_id=t, stamp_s=float(t), cell=(5, t)),
            **kw,
        )
        plan = exe.plan_step(inp)
        return exe.selection_candidates(inp), exe.finish_step(inp, plan)

    assert step(0, query_slot_open=False)[0] == 0  # slot closed: no selection, image 0 waits
    n, out = step(1)
    assert n == 2 and out.query is not None and out.query.n_candidates == 2
    sent = out.query.image_id
    n, out = step(2)
    assert n == 0 and out.query is None  # the one request slot is pending
    n, out = step(3, labels=(LabelEvent(image_id=sent, interesting=True),))
    assert n == 3 and out.query.n_candidates == 3  # the label freed the slot: the other of 0/1, 2 and 3


def unit_records_agree(config, experiment):
    shared = run_unit((config, experiment, 0, 0))
    alone = run_unit((config, experiment, 0, 0), share_prefix=False)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert strip(shared) == strip(alone)
    rollouts = [r for r in shared if r["kind"] == "rollout"]
    assert len(rollouts) == config.rollouts_per_unit and all(r["seconds"] > 0 for r in rollouts)
    return rollouts


@pytest.mark.parametrize("experiment", ["voronoi", "image"])
def test_run_unit_records_equal_the_per_rollout_loop(experiment):
    """Every selector, periods that fork and that do not: the records but ``seconds`` are those of one
    run_mission call per rollout."""
    unit_records_agree(StudyConfig(n_steps=40, map_size=30, periods=(1, 2, 5, 80)), experiment)


def test_run_unit_records_equal_the_per_rollout_loop_learned():
    rollouts = unit_records_agree(
        StudyConfig(n_steps=24, map_size=30, periods=(1, 4, 30), observations=("learned",)), "voronoi"
    )
    assert all("ami_map" in r for r in rollouts)


@pytest.mark.parametrize("period", [5, 320])  # forked, and shared to the end
def test_cpu_seconds_of_the_selectors_add_up_to_what_the_point_cost(world, period):
    import time

    cfgs = configs(period)
    t0 = time.process_time()
    shared = run_missions(world.topic_map.z, world.interest, cfgs, trial_seed=11)
    total = time.process_time() - t0
    parts = sum(r.cpu_seconds for r in shared.values())
    assert all(r.cpu_seconds > 0 for r in shared.values())
    assert 0.8 * total <= parts <= total  # the prefix counted once, not once per selector
