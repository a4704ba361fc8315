"""Selector choices on hand-built cases where the right answer is known, plus a contract every selector meets."""

import numpy as np
import pytest

from corobot.vehicle.planner import TrajectorySet, _first_unvisited
from corobot.vehicle.reward import RewardModel
from corobot.vehicle.selectors import SELECTORS, QueryContext, make_selector, query

E = np.eye(4)


def model_with(z, y):
    return RewardModel().fit(np.asarray(z, float), np.asarray(y))


def two_trajectories(cells_a, cells_b):
    cells = np.array([cells_a, cells_b])
    return TrajectorySet(
        positions=np.zeros(cells.shape + (2,)),
        headings=np.zeros(cells.shape),
        cells=cells,
        counted=_first_unvisited(cells, np.zeros(100, bool)),
    )


def context(**kw):
    base = dict(
        candidate_z=np.array([E[0], E[1], E[2]]),
        model=model_with([E[0], E[1]], [1, 0]),
        map_z=np.tile(E, (25, 1)),
        trajectories=two_trajectories([0, 4, 8], [1, 5, 9]),
        best=0,
    )
    base.update(kw)
    return QueryContext(**base)


@pytest.mark.parametrize("name", sorted(SELECTORS))
def test_contract_every_selector(name):
    """Returns an index into the candidates, utilities of the right shape, deterministic by rng."""
    sel = make_selector(name)
    ctx = context()
    i, u = query(sel, ctx, np.random.default_rng(0), return_utilities=True)
    assert 0 <= i < 3 and u.shape == (3,) and np.all(np.isfinite(u))
    assert query(sel, ctx, np.random.default_rng(0)) == i
    with pytest.raises(ValueError, match="no unlabelled candidates"):
        query(sel, context(candidate_z=np.zeros((0, 4))), np.random.default_rng(0))


def test_unknown_selector_is_named():
    with pytest.raises(ValueError, match="unknown selector 'best'.*regret"):
        make_selector("best")


def test_uniform_takes_the_latest():
    assert query(make_selector("uniform"), context(), np.random.default_rng(0)) == 2


def test_random_is_uniform_over_candidates():
    rng = np.random.default_rng(1)
    picks = [query(make_selector("random"), context(), rng) for _ in range(3000)]
    counts = np.bincount(picks, minlength=3)
    assert np.all(np.abs(counts / 3000 - 1 / 3) < 0.04)


def test_entropy_picks_the_most_uncertain():
    # Topic 0 is surely interesting, topic 1 surely not, topic 2 never labelled -> p near 0.5.
    z = [E[0]] * 5 + [E[1]] * 5
    m = model_with(z, [1] * 5 + [0] * 5)
    assert query(make_selector("entropy"), context(model=m), np.random.default_rng(0)) == 2


def test_infogain_prefers_the_image_of_an_unlabelled_common_topic():
    z = [E[0]] * 5 + [E[1]] * 5
    m = model_with(z, [1] * 5 + [0] * 5)
    # Topic 2 covers most of the map and has never been labelled; topic 3 is absent from the map.
    map_z = np.array([E[2]] * 80 + [E[0]] * 10 + [E[1]] * 10)
    ctx = context(model=m, candidate_z=np.array([E[0], E[3], E[2]]), map_z=map_z)
    i, u = query(make_selector("infogain"), ctx, np.random.default_rng(0), return_utilities=True)
    assert i == 2 and u[2] > u[1] > 0


def test_regret_prefers_the_label_that_could_change_the_plan():
    # Trajectory A crosses topic-0 cells, B topic-1 cells; topic 3 appears on neither.
    # The model is unsure about topics 0 and 1 equally and the robot follows A.
    map_z = np.array([E[0]] * 10 + [E[1]] * 10 + [E[3]] * 80)
    traj = two_trajectories(list(range(0, 10)), list(range(10, 20)))
    m = model_with([E[2], E[2]], [1, 0])  # both classes seen, nothing known about topics 0, 1, 3
    ctx = context(model=m, candidate_z=np.array([E[3], E[1]]), map_z=map_z, trajectories=traj, best=0)
    i, u = query(make_selector("regret"), ctx, np.random.default_rng(0), return_utilities=True)
    assert i == 1 and u[1] > u[0]
    assert np.all(u >= -1e-12)  # the best plan under a model is never worse than the current one under it


def test_regret_equals_the_literal_algorithm():
    """Batched regret == sklearn refit + rescoring for every candidate and label."""
    from sklearn.linear_model import LogisticRegression

    rng = np.random.default_rng(7)
    d = 4
    map_z = rng.dirichlet(np.ones(d), size=100)
    cells = rng.integers(0, 100, (6, 8))
    traj = TrajectorySet(
        positions=np.zeros((6, 8, 2)),
        headings=np.zeros((6, 8)),
        cells=cells,
        counted=_first_unvisited(cells, np.zeros(100, bool)),
    )
    z_lab = rng.dirichlet(np.ones(d), size=10)
    y_lab = np.r_[0, 1, rng.integers(0, 2, 8)]
    m = model_with(z_lab, y_lab)
    best = int(np.argmax(traj.scores(m.predict_proba(map_z))))
    cand = rng.dirichlet(np.ones(d), size=5)
    u = make_selector("regret").utilities(
        QueryContext(candidate_z=cand, model=m, map_z=map_z, trajectories=traj, best=best), None
    )
    for i in range(5):
        expected = 0.0
        p1 = m.predict_proba(cand[i])
        for y, w in ((0, 1 - p1), (1, p1)):
            clf = LogisticRegression(C=1, tol=1e-12, max_iter=100_000).fit(np.vstack([z_lab, cand[i]]), np.r_[y_lab, y])
            scores = traj.scores(clf.predict_proba(map_z)[:, 1])
            expected += w * (scores.max() - scores[best])
        assert u[i] == pytest.approx(expected, abs=1e-5)


def _entropy_nats(p):
    p = np.asarray(p, float)
    return -(p * np.log(p) + (1 - p) * np.log(1 - p))


@pytest.mark.parametrize("C, subset", [(1.0, False), (20.0, True)])
def test_infogain_equals_the_literal_algorithm(C, subset):
    """Eq. 5 by scikit-learn refits: H(map | labels) - sum_y P(y) H(map | labels + (z_i, y)).

    P(y=1) = g(z_i) under the current model; the map entropy is summed over every
    cell, or over ``entropy_cells`` when given.
    """
    from sklearn.linear_model import LogisticRegression

    rng = np.random.default_rng(11)
    d = 4
    map_z = rng.dirichlet(np.ones(d) * 0.5, size=120)
    z_lab = rng.dirichlet(np.ones(d) * 0.5, size=40)
    y_lab = (z_lab[:, 0] + 0.1 * rng.standard_normal(40) > 0.3).astype(int)  # interest follows topic 0
    y_lab[:2] = (0, 1)
    m = RewardModel(C=C).fit(z_lab, y_lab)
    cand = np.vstack([rng.dirichlet(np.ones(d) * 0.5, size=5), E[0], E[1]])
    cells = np.sort(rng.choice(120, size=40, replace=False)) if subset else None
    u = make_selector("infogain").utilities(
        QueryContext(candidate_z=cand, model=m, map_z=map_z, entropy_cells=cells), None
    )
    z_eval = map_z if cells is None else map_z[cells]
    now = LogisticRegression(C=C, tol=1e-12, max_iter=100_000).fit(z_lab, y_lab)
    h_now = _entropy_nats(now.predict_proba(z_eval)[:, 1]).sum()
    p_of = now.predict_proba(cand)[:, 1]
    assert np.ptp(p_of) > 0.2  # the candidates' P(y=1) differ: a swapped expectation would show
    for i in range(len(cand)):
        expected = h_now
        for y, w in ((0, 1 - p_of[i]), (1, p_of[i])):
            clf = LogisticRegression(C=C, tol=1e-12, max_iter=100_000).fit(np.vstack([z_lab, cand[i]]), np.r_[y_lab, y])
            expected -= w * _entropy_nats(clf.predict_proba(z_eval)[:, 1]).sum()
        assert u[i] == pytest.approx(expected, abs=1e-5), i


def test_fast_arithmetic_gives_the_plain_formulas_utilities():
    """infogain and regret from the same temporary fits, by the plain sigmoid and entropy: equal to rounding.

    The oracle is eq. 5 and Algorithm 4 written out with the tanh sigmoid and clipped entropy the module
    used before its speed-up; saturated logits (|a| > 28, where the entropy is clipped) are included.
    """
    from corobot.vehicle.reward import augment, binary_entropy, sigmoid

    rng = np.random.default_rng(21)
    d = 4
    map_z = np.vstack([rng.dirichlet(np.ones(d) * 0.3, size=300), E])
    z_lab = rng.dirichlet(np.ones(d) * 0.3, size=30)
    y_lab = (z_lab[:, 0] > 0.3).astype(int)  # separable by topic 0: large weights, saturated logits
    y_lab[:2] = (0, 1)
    m = RewardModel(C=1e4).fit(z_lab, y_lab)  # nearly unregularised: weights of ~100
    cand = rng.dirichlet(np.ones(d) * 0.3, size=12)
    cells = rng.integers(0, len(map_z), (8, 10))
    traj = TrajectorySet(
        positions=np.zeros((8, 10, 2)),
        headings=np.zeros((8, 10)),
        cells=cells,
        counted=_first_unvisited(cells, np.zeros(len(map_z), bool)),
    )
    best = int(np.argmax(traj.scores(m.predict_proba(map_z))))
    ctx = QueryContext(candidate_z=cand, model=m, map_z=map_z, trajectories=traj, best=best)
    W = m.refit_with(np.vstack([cand, cand]), np.r_[np.zeros(12), np.ones(12)])
    assert (np.abs(augment(map_z) @ W.T) > 28).mean() > 0.2  # the clipped tails are exercised
    p1 = m.predict_proba(cand)
    expect = lambda v: (1 - p1) * v[:12] + p1 * v[12:]  # noqa: E731
    h_after = binary_entropy(sigmoid(augment(map_z) @ W.T)).sum(0)
    infogain = binary_entropy(m.predict_proba(map_z)).sum() - expect(h_after)
    np.testing.assert_allclose(make_selector("infogain").utilities(ctx, None), infogain, rtol=1e-12, atol=1e-11)
    scores = np.stack([traj.scores(sigmoid(augment(map_z) @ w)) for w in W])  # (24, K)
    regret = expect(scores.max(1) - scores[:, best])
    np.testing.assert_allclose(make_selector("regret").utilities(ctx, None), regret, rtol=1e-12, atol=1e-13)
