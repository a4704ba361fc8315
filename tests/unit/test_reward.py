import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.linear_model import LogisticRegression

from corobot.vehicle.reward import RewardModel, binary_entropy, sigmoid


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


# ------------------------------------------------ the fast exact fit against scikit-learn
def tight_sklearn(z, y, C=1.0):
    """The oracle: scikit-learn's own Newton solver run to 1e-14."""
    clf = LogisticRegression(C=C, solver="newton-cholesky", tol=1e-14, max_iter=10_000).fit(z, y)
    return np.r_[clf.coef_[0], clf.intercept_]


def degenerate_sets():
    """Label sets where a hand-written Newton is most likely to go wrong."""
    rng = np.random.default_rng(5)
    e = np.eye(8)
    sets = {
        "separable by topic 0": (np.vstack([e[0], e[0], e[1], e[2], 0.5 * (e[0] + e[3])]), [1, 1, 0, 0, 1]),
        "duplicates with both labels": (np.vstack([e[4]] * 4 + [e[5]] * 3), [1, 0, 1, 1, 0, 0, 0]),
        "one label of each": (np.vstack([e[6], e[7]]), [1, 0]),
        "identical images": (np.tile(rng.dirichlet(np.ones(8)), (6, 1)), [0, 1, 1, 1, 1, 1]),
        "one positive among many": (rng.dirichlet(np.full(8, 0.3), size=200), np.r_[1, np.zeros(199, int)]),
    }
    return sets


@pytest.mark.parametrize("name", list(degenerate_sets()))
@pytest.mark.parametrize("C", [1.0, 20.0])
def test_newton_fit_matches_sklearn_on_separable_and_degenerate_sets(name, C):
    z, y = degenerate_sets()[name]
    y = np.asarray(y)
    w = RewardModel(C=C).fit(z, y).weights_
    np.testing.assert_allclose(w, tight_sklearn(z, y, C), atol=1e-6)
    np.testing.assert_allclose(w, RewardModel(C=C, solver="sklearn").fit(z, y).weights_, atol=1e-6)


@pytest.mark.parametrize("seed", range(8))
def test_newton_fit_matches_sklearn_on_random_sets_cold_and_warm(seed):
    rng = np.random.default_rng(seed)
    z, y = random_problem(rng, int(rng.integers(3, 300)))
    y[:2] = [0, 1]
    ref = tight_sklearn(z, y)
    cold = RewardModel().fit(z, y).weights_
    # warm start from the fit without the last label, as the executive does, and from far away
    previous = RewardModel().fit(z[:-1], y[:-1]).weights_
    warm = RewardModel().fit(z, y, initial_weights=previous).weights_
    far = RewardModel().fit(z, y, initial_weights=np.full(9, 5.0)).weights_
    for w in (cold, warm, far):
        np.testing.assert_allclose(w, ref, atol=1e-9)  # the docstring's promise, with room: ~1e-11 is typical
    np.testing.assert_allclose(warm, cold, atol=1e-10)  # the start changes the path, not the optimum


@pytest.mark.parametrize("labels", [[1], [0], [1, 1, 1], [0, 0]])
def test_one_class_is_the_laplace_constant_for_both_solvers(labels):
    z = np.random.default_rng(1).dirichlet(np.ones(8), size=len(labels))
    for solver in RewardModel.SOLVERS:
        w = RewardModel(solver=solver).fit(z, np.array(labels)).weights_
        n, k = len(labels), sum(labels)
        assert not w[:-1].any() and sigmoid(w[-1]) == pytest.approx((k + 1) / (n + 2))


def test_sklearn_solver_is_scikit_learns_fit_and_unknown_solver_is_refused():
    rng = np.random.default_rng(2)
    z, y = random_problem(rng, 40)
    y[:2] = [0, 1]
    clf = LogisticRegression(C=1.0, solver="newton-cholesky", tol=1e-8, max_iter=1000).fit(z, y)
    np.testing.assert_array_equal(RewardModel(solver="sklearn").fit(z, y).weights_, np.r_[clf.coef_[0], clf.intercept_])
    with pytest.raises(ValueError, match="unknown reward solver 'lbfgs'"):
        RewardModel(solver="lbfgs").fit(z, y)


def test_fast_sigmoid_and_entropy_sums_equal_the_plain_formulas_to_rounding():
    from corobot.vehicle.reward import entropy_sums, expit_

    rng = np.random.default_rng(9)
    a = np.r_[rng.normal(0, 8, 5000), -800.0, -40.0, -28.0, 0.0, 28.0, 40.0, 800.0]
    from scipy.special import expit  # an independent, accurate sigmoid

    np.testing.assert_allclose(expit_(a.copy()), expit(a), rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(expit_(a.copy()), sigmoid(a), atol=1e-16)  # tanh's form loses accuracy near 0
    x = np.c_[rng.normal(0, 10, (300, 3)), np.ones(300)]  # logits from -60 to 60: the clipped tails too
    W = rng.normal(0, 1, (50, 4))
    expected = binary_entropy(sigmoid(x @ W.T)).sum(0)
    np.testing.assert_allclose(entropy_sums(x, W, chunk=16), expected, rtol=1e-13)


def penalised_reference(z, y, C=1.0):
    """The minimiser of 0.5 |(w, b)|^2 + C sum logloss -- intercept penalised too -- by SciPy's BFGS."""
    from scipy.optimize import minimize

    X = np.c_[z, np.ones(len(z))]
    s = 2.0 * np.asarray(y, dtype=float) - 1.0  # labels as -1 / +1: logloss = log(1 + exp(-s a))

    def objective(w):
        a = X @ w
        p = 0.5 * (1.0 + np.tanh(0.5 * -s * a))  # sigmoid(-s a)
        return 0.5 * w @ w + C * np.logaddexp(0.0, -s * a).sum(), w - C * (s * p) @ X

    return minimize(objective, np.zeros(X.shape[1]), jac=True, method="BFGS", options=dict(gtol=1e-12)).x


@pytest.mark.parametrize("labels", [[0], [0, 0, 0, 0, 0], [1, 1, 1]])
def test_one_class_penalised_is_the_penalised_optimum(labels):
    rng = np.random.default_rng(len(labels))
    z = rng.dirichlet(np.full(5, 0.5), size=len(labels))
    model = RewardModel(one_class="penalised").fit(z, np.array(labels))
    np.testing.assert_allclose(model.weights_, penalised_reference(z, labels), atol=1e-7)


def test_one_class_penalised_tells_a_topic_labelled_dull_from_one_never_labelled():
    z = np.tile(np.r_[0.9, 0.1 / 3 * np.ones(3)], (4, 1))  # four "not interesting" images, mostly topic 0
    p = RewardModel(one_class="penalised").fit(z, np.zeros(4)).predict_proba(np.eye(4))
    assert p[0] < p[1] - 0.1  # the dull topic is predicted duller than one nothing was said of
    np.testing.assert_allclose(p[1:], p[1], rtol=1e-9)  # the never-labelled topics alike
    assert p[1] < 0.5  # and below a coin: every label so far said "no"
    constant = RewardModel().fit(z, np.zeros(4)).predict_proba(np.eye(4))
    np.testing.assert_allclose(constant, 1 / 6)  # the paper's rule cannot tell them apart


def test_batched_refit_from_one_class_penalised():
    rng = np.random.default_rng(5)
    z = rng.dirichlet(np.ones(6), size=9)
    y = np.zeros(9, dtype=int)
    model = RewardModel(one_class="penalised").fit(z, y)
    z_extra = rng.dirichlet(np.ones(6), size=3)
    W = model.refit_with(np.vstack([z_extra, z_extra]), np.r_[np.zeros(3), np.ones(3)])
    for b in range(3):  # "no": still one class, the penalised optimum; "yes": both classes, scikit-learn's fit
        np.testing.assert_allclose(W[b], penalised_reference(np.vstack([z, z_extra[b]]), np.r_[y, 0]), atol=1e-7)
        np.testing.assert_allclose(W[3 + b], reference_weights(np.vstack([z, z_extra[b]]), np.r_[y, 1]), atol=2e-6)
    unfitted = RewardModel.unfitted(6, one_class="penalised")
    assert unfitted.predict_proba(np.eye(6)) == pytest.approx(np.full(6, 0.5))  # no labels: a coin, either rule
    W = unfitted.refit_with(z_extra[:1], np.zeros(1))
    np.testing.assert_allclose(W[0], penalised_reference(z_extra[:1], [0]), atol=1e-7)
    with pytest.raises(ValueError, match="unknown one-class rule 'laplace'"):
        RewardModel(one_class="laplace").fit(z, y)
