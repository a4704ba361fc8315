import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from sklearn.linear_model import LogisticRegression

from vehicle.reward import RewardModel, binary_entropy, sigmoid


def reference_weights(z, y, C=1.0):
    clf = LogisticRegression(C=C, tol=1e-12, max_iter=100_000).fit(z, y)
    return np.r_[clf.coef_[0], clf.intercept_]


def random_problem(rng, n, d=8):
    z = rng.dirichlet(np.full(d, 0.5), size=n)
    y = (rng.random(n) < z @ rng.random(d)).astype(int)
    return z, y


def test_fit_matches_sklearn_and_predicts_probabilities():
    rng = np.random.default_rng(0)
    z, y = random_problem(rng, 60)
    y[:2] = [0, 1]
    model = RewardModel().fit(z, y)
    np.testing.assert_allclose(model.weights_, reference_weights(z, y), atol=1e-5)
    p = model.predict_proba(z)
    assert p.shape == (60,) and np.all((p > 0) & (p < 1))


@pytest.mark.parametrize("labels, expected", [([], 0.5), ([0, 0, 0], 1 / 5), ([1, 1], 3 / 4)])
def test_single_class_or_no_labels_is_the_laplace_constant(labels, expected):
    z = np.full((len(labels), 4), 0.25)
    model = RewardModel().fit(z, np.array(labels))
    assert model.weights_[:-1] == pytest.approx(np.zeros(4))
    assert model.predict_proba(np.eye(4)) == pytest.approx(np.full(4, expected))


@pytest.mark.parametrize("n", [2, 10, 80])
def test_batched_refit_matches_sklearn_to_tight_tolerance(n):
    rng = np.random.default_rng(n)
    z, y = random_problem(rng, n)
    y[:2] = [0, 1]
    model = RewardModel().fit(z, y)
    z_extra = rng.dirichlet(np.full(8, 0.5), size=12)
    y_extra = np.tile([0, 1], 6)
    W = model.refit_with(z_extra, y_extra)
    for b in range(12):
        ref = reference_weights(np.vstack([z, z_extra[b]]), np.r_[y, y_extra[b]])
        np.testing.assert_allclose(W[b], ref, atol=2e-6)


def test_batched_refit_from_one_class_reaches_the_two_class_optimum():
    rng = np.random.default_rng(3)
    z = rng.dirichlet(np.ones(8), size=20)
    y = np.zeros(20, dtype=int)  # only "not interesting" so far: constant model
    model = RewardModel().fit(z, y)
    z_extra = rng.dirichlet(np.ones(8), size=4)
    W = model.refit_with(z_extra, np.array([1, 1, 0, 0]))
    for b in range(2):
        np.testing.assert_allclose(W[b], reference_weights(np.vstack([z, z_extra[b]]), np.r_[y, 1]), atol=2e-6)
    for b in (2, 3):  # still one class: the Laplace constant over 21 labels
        assert sigmoid(W[b][-1]) == pytest.approx(1 / 23) and not W[b][:-1].any()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 30), conc=st.sampled_from([0.1, 1.0, 10.0]))
def test_batched_refit_property(seed, n, conc):
    rng = np.random.default_rng(seed)
    z = rng.dirichlet(np.full(6, conc), size=n)
    y = rng.integers(0, 2, n)
    model = RewardModel().fit(z, y)
    z_extra = rng.dirichlet(np.full(6, conc), size=3)
    y_extra = rng.integers(0, 2, 3)
    W = model.refit_with(z_extra, y_extra)
    for b in range(3):
        yy = np.r_[y, y_extra[b]]
        if 0 < yy.sum() < len(yy):
            np.testing.assert_allclose(W[b], reference_weights(np.vstack([z, z_extra[b]]), yy), atol=1e-5)
        else:
            assert not W[b][:-1].any()


def test_binary_entropy_limits():
    assert binary_entropy(np.array([0.5]))[0] == pytest.approx(np.log(2))
    assert binary_entropy(np.array([0.0, 1.0])) == pytest.approx([0, 0], abs=1e-9)
