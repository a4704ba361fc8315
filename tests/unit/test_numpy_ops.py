"""vehicle.numpy_ops against the libraries it stands in for (scikit-learn, SciPy) as oracles.

k-means++ must pick the same indices (a discrete output: compared exactly) and so the same centres; the
filters must agree with scipy.ndimage to 1e-12 relative (they match to the bit on the machines tried, but
another CPU's libm may differ in the last bit of exp)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.special import expit as scipy_expit
from sklearn.cluster import kmeans_plusplus as sklearn_kmeans_plusplus

from corobot.vehicle import numpy_ops

RTOL = 1e-12


@pytest.mark.parametrize("seed", range(12))
def test_kmeans_plusplus_picks_scikit_learns_seeds(seed):
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(10, 400)), int(rng.integers(2, 12))
    X = rng.normal(size=(n, 15)) * rng.uniform(0.1, 3.0, size=15)
    if seed % 3 == 0:
        X[: n // 2] = X[0]  # many duplicates: zero distances, the potential concentrated elsewhere
    want_centres, want_idx = sklearn_kmeans_plusplus(X, k, random_state=seed)
    centres, idx = numpy_ops.kmeans_plusplus(X, k, seed=seed)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(centres, want_centres)
    inertia = ((X[:, None] - centres[None]) ** 2).sum(-1).min(1).sum()
    want = ((X[:, None] - want_centres[None]) ** 2).sum(-1).min(1).sum()
    assert inertia == pytest.approx(want, rel=RTOL)


def test_kmeans_plusplus_on_the_perception_s_first_image_and_too_few_rows():
    from corobot.vehicle.perception import PerceptionConfig, canonical, patch_features

    img = np.random.default_rng(5).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    f = patch_features(canonical(img, 32), PerceptionConfig())
    _, want = sklearn_kmeans_plusplus(f, 10, random_state=0)
    np.testing.assert_array_equal(numpy_ops.kmeans_plusplus(f, 10, seed=0)[1], want)
    with pytest.raises(ValueError, match="n_samples=3"):
        numpy_ops.kmeans_plusplus(f[:3], 10, seed=0)


@pytest.mark.parametrize("sigma", [0.5, 1.5, 2.0, 7.3, 40.0])
@pytest.mark.parametrize("mode", ["reflect", "mirror", "constant"])
def test_gaussian_filter_and_correlate1d_are_ndimage_s(sigma, mode):
    rng = np.random.default_rng(int(sigma * 10))
    a = rng.uniform(size=(32, 20, 3))  # 40.0: a kernel wider than the image (reflected more than once)
    np.testing.assert_allclose(
        numpy_ops.gaussian_filter(a, (sigma, sigma, 0), mode=mode),
        ndimage.gaussian_filter(a, (sigma, sigma, 0), mode=mode),
        rtol=RTOL,
        atol=1e-15,
    )
    long = rng.uniform(size=(numpy_ops._MATRIX_MAX + 9, 4))  # an axis too long for the matrix: the passes
    np.testing.assert_allclose(
        numpy_ops.gaussian_filter(long, sigma, mode=mode),
        ndimage.gaussian_filter(long, sigma, mode=mode),
        rtol=RTOL,
        atol=1e-15,
    )
    w = numpy_ops.gaussian_kernel1d(sigma)
    for axis in (0, 1):
        np.testing.assert_allclose(
            numpy_ops.correlate1d(a, w, axis, mode), ndimage.correlate1d(a, w, axis=axis, mode=mode), rtol=RTOL
        )


def test_correlate1d_refuses_what_it_does_not_implement():
    with pytest.raises(ValueError, match="symmetric"):
        numpy_ops.correlate1d(np.ones(5), np.array([1.0, 2.0, 3.0]), 0)
    with pytest.raises(ValueError, match="mode"):
        numpy_ops.correlate1d(np.ones(5), np.array([1.0, 2.0, 1.0]), 0, mode="wrap")


def test_expit_is_scipy_s_over_the_whole_range_without_warnings():
    x = np.r_[np.random.default_rng(0).normal(scale=30, size=5000), -1e4, -745.2, 0.0, 745.2, 1e4]
    with np.errstate(all="raise"):
        got = numpy_ops.expit(x)
    np.testing.assert_allclose(got, scipy_expit(x), rtol=RTOL, atol=1e-300)


def test_correlate1d_at_some_indices_is_the_full_output_taken_there():
    rng = np.random.default_rng(9)
    a = rng.uniform(size=(40, 30, 3))
    w = numpy_ops.gaussian_kernel1d(2.5)
    for at in (np.arange(1, 40, 4), np.array([0, 3, 4, 17, 39]), np.array([5])):  # evenly spaced, not, one
        for mode in ("mirror", "constant"):
            want = ndimage.correlate1d(a, w, axis=0, mode=mode).take(at, 0)
            np.testing.assert_allclose(numpy_ops.correlate1d(a, w, 0, mode, at=at), want, rtol=RTOL)
