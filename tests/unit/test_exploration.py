"""The exploring score (vehicle/exploration.py): hand-computed values, and the planner and the regret
selector ranking by it (and by nothing else: with kappa 0 or a known map, the greedy score bit for bit)."""

import math

import numpy as np
import pytest

from corobot.shared.errors import ConfigError
from corobot.vehicle.executive import Executive, ExecutiveConfig, ImageObservation, LabelEvent, StepInput
from corobot.vehicle.exploration import logit_sd, optimistic_reward
from corobot.vehicle.observation import LearnedObservationModel, OracleObservationModel
from corobot.vehicle.perception import PerceptionConfig
from corobot.vehicle.planner import PlannerConfig, TrajectorySet, _first_unvisited
from corobot.vehicle.reward import RewardModel
from corobot.vehicle.selectors import QueryContext, make_selector
from corobot.vehicle.spatial import SpatialConfig, SpatialTopicModel


def sig(a):
    return 1.0 / (1.0 + math.exp(-a))


def test_hand_computed_two_topics():
    # w = (2, -2), b = 0.5; belief Dirichlet(1 * (0.5, 0.5)) = Dirichlet(0.5, 0.5): z1 ~ Beta(0.5, 0.5),
    # Var z1 = 0.25 / (1 * 2) = 0.125, w.z = 4 z1 - 2 + 0.5 -> Var = 16 * 0.125 = 2, mean 0.5.
    W = np.array([[2.0, -2.0, 0.5]])
    z = np.array([[0.5, 0.5]])
    assert logit_sd(z, np.array([1.0]), W)[0, 0] == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert optimistic_reward(z, np.array([1.0]), W, 1.0)[0, 0] == pytest.approx(sig(0.5 + math.sqrt(2)), rel=1e-12)
    # observed (inf) or kappa 0: the plain predicted reward
    assert optimistic_reward(z, np.array([np.inf]), W, 3.0)[0, 0] == pytest.approx(sig(0.5), rel=1e-12)
    assert optimistic_reward(z, np.array([1.0]), W, 0.0)[0, 0] == pytest.approx(sig(0.5), rel=1e-12)
    # a reward model that cannot tell the topics apart gives no bonus, however unknown the cell
    assert logit_sd(z, np.array([0.01]), np.array([[1.0, 1.0, 0.0]]))[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_sd_matches_dirichlet_samples():
    """An independent check of the variance formula: Monte Carlo over the Dirichlet itself."""
    rng = np.random.default_rng(3)
    m, A = np.array([0.6, 0.3, 0.1]), 2.5
    W = np.array([[1.5, -0.7, 3.0, 0.2], [0.0, 2.0, -1.0, -1.0]])
    samples = rng.dirichlet(A * m, size=400_000)
    expected = (samples @ W[:, :3].T).std(0)
    np.testing.assert_allclose(logit_sd(m[None], np.array([A]), W)[:, 0], expected, rtol=0.01)


def test_spatial_concentration_is_prior_plus_evidence():
    s = SpatialTopicModel((5, 5), 2, SpatialConfig(predictor="kernel", bandwidth_cells=1.0, prior_strength=0.5))
    s.add(2 * 5 + 2, np.array([1.0, 0.0]))
    s.update()
    conc = s.concentration()
    assert conc[12] == np.inf  # observed: z known
    assert conc[13] == pytest.approx(0.5 + math.exp(-0.5), rel=1e-12)  # one cell away, h = 1
    assert conc[0] == pytest.approx(0.5 + math.exp(-4.0), rel=1e-12)  # (0, 0): distance^2 = 8


def trajectories(rows, n_cells=10):
    cells = np.array(rows)
    return TrajectorySet(
        positions=np.zeros(cells.shape + (2,)),
        headings=np.zeros(cells.shape),
        cells=cells,
        counted=_first_unvisited(cells, np.zeros(n_cells, bool)),
    )


def test_the_bound_turns_the_planner_towards_the_unknown():
    """Trajectory 0 crosses two known cells of reward 0.3, trajectory 1 two unknown cells of mean reward
    0.2 and logit sd 1: greedy prefers 0 (0.6 > 0.4); kappa 1 prefers 1 (2 sig(logit 0.2 + 1) = 0.809)."""
    W = np.array([[2.0, -2.0, 0.0]])  # logit = 4 z1 - 2
    z = np.zeros((10, 2))
    z1_known = (math.log(0.3 / 0.7) + 2) / 4
    z[[0, 1]] = [z1_known, 1 - z1_known]
    # the unknown cells: logit(0.2) = 4 z1 - 2 and sd 1 = 4 sqrt(z1 (1 - z1) / (A + 1))
    z1 = (math.log(0.2 / 0.8) + 2) / 4
    z[[2, 3]] = [z1, 1 - z1]
    A = 16 * z1 * (1 - z1) - 1
    conc = np.array([np.inf, np.inf, A, A] + [np.inf] * 6)
    traj = trajectories([[0, 1], [2, 3]])
    greedy = traj.scores(optimistic_reward(z, conc, W, 0.0)[0])
    explore = traj.scores(optimistic_reward(z, conc, W, 1.0)[0])
    np.testing.assert_allclose(greedy, [0.6, 0.4], rtol=1e-12)
    np.testing.assert_allclose(explore, [0.6, 2 * sig(math.log(0.25) + 1)], rtol=1e-12)
    assert np.argmax(greedy) == 0 and np.argmax(explore) == 1


def test_regret_scores_trajectories_by_the_planners_bound():
    """Regret with exploration on equals, per candidate, the expectation over its label of
    max_k score_k - score_best, each score the sum of the bound under the refitted model (by a loop)."""
    rng = np.random.default_rng(0)
    E = np.eye(3)
    model = RewardModel().fit(np.array([E[0], E[1], E[0]]), np.array([1.0, 0.0, 1.0]))
    map_z = rng.dirichlet(np.ones(3), size=20)
    conc = rng.uniform(0.2, 3.0, size=20)
    conc[[0, 5]] = np.inf
    traj = trajectories([[0, 1, 2], [3, 4, 5], [6, 7, 1]], n_cells=20)
    cand = np.array([E[2], [0.2, 0.2, 0.6]])
    ctx = QueryContext(
        candidate_z=cand, model=model, map_z=map_z, trajectories=traj, best=0, concentration=conc, explore_sd=1.5
    )
    got = make_selector("regret").utilities(ctx, rng)
    W = model.refit_with(np.vstack([cand, cand]), np.r_[np.zeros(2), np.ones(2)])
    p1 = model.predict_proba(cand)
    want = []
    for i in range(2):
        regret = []
        for w in (W[i], W[2 + i]):
            scores = []
            for row in traj.cells:
                total = 0.0
                for c in dict.fromkeys(row):  # each cell once
                    mean = float(map_z[c] @ w[:3] + w[3])
                    var = (float(map_z[c] @ w[:3] ** 2) - float(map_z[c] @ w[:3]) ** 2) / (conc[c] + 1)
                    total += sig(mean + 1.5 * math.sqrt(max(var, 0.0)))
                scores.append(total)
            regret.append(max(scores) - scores[0])
        want.append((1 - p1[i]) * regret[0] + p1[i] * regret[1])
    np.testing.assert_allclose(got, want, rtol=1e-9)
    ctx0 = QueryContext(candidate_z=cand, model=model, map_z=map_z, trajectories=traj, best=0)
    assert not np.allclose(make_selector("regret").utilities(ctx0, rng), want)  # the bound changed them


def run(exe, cells, n=8):
    """A few steps on the given path, labels every other step; the waypoints chosen each step."""
    out = []
    for t, cell in enumerate(cells[:n]):
        labels = [LabelEvent(image_id=t - 1, interesting=t % 2 == 1)] if t else []  # the even images
        image = np.full((16, 16, 3), (40, 90, 120) if t % 2 else (200, 170, 90), np.uint8)
        image[::2, ::3] = 230
        o = ImageObservation(image_id=t, stamp_s=float(t), cell=cell, image=image)
        step = exe.step(
            StepInput(
                now_s=float(t), position=tuple(map(float, cell)), heading_rad=0.0, observation=o, labels=tuple(labels)
            )
        )
        out.append((step.waypoints.copy(), step.query and step.query.image_id))
    return out


PATH = [(10, 10 + i) for i in range(8)]


def test_the_oracle_is_greedy_whatever_the_setting():
    z = np.random.default_rng(1).dirichlet(np.ones(4), size=(30, 30))
    runs = [
        run(
            Executive(
                ExecutiveConfig(selector="regret", seed=4, planner=PlannerConfig(explore_sd=k)),
                OracleObservationModel(z),
            ),
            PATH,
        )
        for k in (0.0, 2.0)
    ]
    for (wa, qa), (wb, qb) in zip(*runs):
        assert np.array_equal(wa, wb) and qa == qb


def test_a_learned_vehicle_plans_differently_with_the_bound():
    def learned():  # k-means: on 8 steps of a 30 x 30 world the words model is too sure for the bound to move
        return LearnedObservationModel(
            (30, 30),
            PerceptionConfig(n_topics=3, refine_every=4, model="kmeans"),
            SpatialConfig(predictor="kernel", bandwidth_cells=2.0),
        )

    greedy = run(Executive(ExecutiveConfig(selector="regret", seed=4), learned()), PATH)
    zero = run(
        Executive(ExecutiveConfig(selector="regret", seed=4, planner=PlannerConfig(explore_sd=0.0)), learned()), PATH
    )
    bound = run(
        Executive(ExecutiveConfig(selector="regret", seed=4, planner=PlannerConfig(explore_sd=3.0)), learned()), PATH
    )
    assert all(np.array_equal(a[0], b[0]) and a[1] == b[1] for a, b in zip(greedy, zero))
    assert any(not np.array_equal(a[0], b[0]) for a, b in zip(greedy, bound))


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_bad_weight_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="planner.explore_sd"):
        PlannerConfig(explore_sd=bad).validate()


def test_study_flag_reaches_the_learned_planner_only():
    import argparse

    from corobot.sim.study import experiment_cli
    from corobot.sim.study.experiment import mission_config

    p = argparse.ArgumentParser()
    experiment_cli.add_arguments(p)
    config = experiment_cli.study_config(p.parse_args(["--explore-sd", "1.5", "--observation", "oracle,learned"]))
    assert mission_config(config, "regret", 5, observation="learned").executive.planner.explore_sd == 1.5
    assert mission_config(config, "regret", 5, observation="oracle").executive.planner.explore_sd == 0.0
    assert "explore-sd=1.5" in str(experiment_cli.default_out(config, full=False))
    with pytest.raises(ConfigError, match="explore_sd"):
        experiment_cli.study_config(p.parse_args(["--explore-sd", "-1"]))
