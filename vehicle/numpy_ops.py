"""Plain-numpy stand-ins for the few scikit-learn and SciPy calls the vehicle makes.

Theory of operation: the vehicle is meant for an embedded computer, and importing
``sklearn.cluster`` for one k-means++ seeding costs about 65 MB of resident memory, ``scipy.ndimage``
about 26 MB, ``scipy.special`` (for ``expit``) the SciPy core. Each function here does the same
arithmetic as the library call it replaces, in the same order, so the results are the library's
(indices exactly, floats to the last bit on this machine: the tests check equality, and a stated
1e-12 relative tolerance for another CPU's libm). The tests hold every function to its library as an oracle.

* :func:`kmeans_plusplus`: ``sklearn.cluster.kmeans_plusplus(X, k, random_state=seed)`` (scikit-learn
  1.x's greedy k-means++, ``2 + int(log k)`` local trials, unit sample weights, the same
  ``RandomState`` draws), returning the same centres and indices;
* :func:`correlate1d`: ``scipy.ndimage.correlate1d`` for an odd, symmetric kernel with mode
  ``"constant"`` (zero outside), ``"reflect"`` (half-sample symmetric, ``c b a | a b c``) or
  ``"mirror"`` (whole-sample symmetric, ``c b | a b c``),
  summed as ndimage's C loop sums a symmetric kernel (the centre tap, then the pairs from the outermost in);
* :func:`gaussian_filter`: ``scipy.ndimage.gaussian_filter`` (truncate 4, per-axis sigma, 0 = skip);
* :func:`expit`: ``scipy.special.expit``, ``1 / (1 + exp(-x))``.
"""

from __future__ import annotations

import functools

import numpy as np


def kmeans_plusplus(X: np.ndarray, n_clusters: int, *, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(centres (k, F), indices (k,)) chosen from the rows of X (n, F) float64 by greedy k-means++."""
    X = np.asarray(X, dtype=np.float64)
    n = X.shape[0]
    if n < n_clusters:
        raise ValueError(f"n_samples={n} should be >= n_clusters={n_clusters}")
    rs = np.random.RandomState(seed)  # scikit-learn's check_random_state(int)
    weight = np.ones(n)
    x_sq = np.einsum("ij,ij->i", X, X)  # sklearn's row_norms(X, squared=True)
    n_local_trials = 2 + int(np.log(n_clusters))
    indices = np.full(n_clusters, -1, dtype=int)
    first = rs.choice(n, p=weight / weight.sum())
    indices[0] = first
    closest = _sq_distances(X[first][None], X, x_sq)[0]
    pot = closest @ weight
    for c in range(1, n_clusters):
        draws = rs.uniform(size=n_local_trials) * pot
        candidates = np.searchsorted(np.cumsum(weight * closest), draws)
        np.clip(candidates, None, closest.size - 1, out=candidates)  # round-off may overshoot the last
        dist = _sq_distances(X[candidates], X, x_sq)
        np.minimum(closest, dist, out=dist)
        pots = dist @ weight.reshape(-1, 1)
        best = int(np.argmin(pots))
        pot, closest = pots[best], dist[best]
        indices[c] = candidates[best]
    return X[indices].copy(), indices


def _sq_distances(A: np.ndarray, X: np.ndarray, x_sq: np.ndarray) -> np.ndarray:
    """(a, n) squared distances as scikit-learn's _euclidean_distances: -2 A.X^T + |A|^2 + |X|^2, >= 0."""
    d = -2 * (A @ X.T)
    d += np.einsum("ij,ij->i", A, A)[:, None]
    d += x_sq[None, :]
    return np.maximum(d, 0.0, out=d)


def correlate1d(
    a: np.ndarray, weights: np.ndarray, axis: int, mode: str = "constant", at: np.ndarray | None = None
) -> np.ndarray:
    """``scipy.ndimage.correlate1d(a, weights, axis, mode=mode)`` for an odd symmetric ``weights``;
    with ``at`` (indices along ``axis``) only the output there, ``correlate1d(...).take(at, axis)``."""
    a = np.asarray(a, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    r = (len(w) - 1) // 2
    if len(w) % 2 != 1 or not np.array_equal(w, w[::-1]):
        raise ValueError("correlate1d here takes an odd, symmetric kernel only")
    a = np.moveaxis(a, axis, 0)
    n = a.shape[0]
    pad = [(r, r)] + [(0, 0)] * (a.ndim - 1)
    if mode == "constant":
        padded = np.pad(a, pad, mode="constant")
    elif mode in ("reflect", "mirror"):
        padded = a[_symmetric_index(np.arange(-r, n + r), n, whole=mode == "mirror")]
    else:
        raise ValueError(f"mode {mode!r}: only 'constant', 'reflect' and 'mirror'")
    if at is None:
        out = padded[r : r + n] * w[r]
        for j in range(r, 0, -1):  # ndimage's order: the outermost pair first
            out += (padded[r - j : r - j + n] + padded[r + j : r + j + n]) * w[r - j]
    else:
        at = np.asarray(at, dtype=int) + r
        step = at[1] - at[0] if len(at) > 1 else 1
        if step > 0 and (np.diff(at) == step).all():  # evenly spaced (a resize's taps): slices, not copies
            stop = at[-1] + 1

            def tap(shift: int) -> np.ndarray:
                return padded[at[0] + shift : stop + shift : step]
        else:

            def tap(shift: int) -> np.ndarray:
                return padded[at + shift]

        out = tap(0) * w[r]
        for j in range(r, 0, -1):
            out += (tap(-j) + tap(j)) * w[r - j]
    return np.moveaxis(out, 0, axis)


def _symmetric_index(idx: np.ndarray, n: int, *, whole: bool) -> np.ndarray:
    """Indices into a length-n axis for ``idx`` outside it: reflected about the edge (half-sample),
    or about the edge sample (``whole``: mirror), repeated as often as needed."""
    if whole:
        if n == 1:
            return np.zeros_like(idx)
        period = 2 * n - 2
        idx = np.mod(idx, period)
        return np.where(idx >= n, period - idx, idx)
    period = 2 * n
    idx = np.mod(idx, period)
    return np.where(idx >= n, period - 1 - idx, idx)


@functools.lru_cache(maxsize=64)
def gaussian_kernel1d(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """scipy.ndimage's 1-D Gaussian weights: radius int(truncate * sigma + 0.5), normalised to sum 1
    (cached: the same few sigmas every step; read-only)."""
    radius = int(truncate * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (float(sigma) * float(sigma)) * x**2)
    phi = phi / phi.sum()
    phi.setflags(write=False)
    return phi


def gaussian_filter(a: np.ndarray, sigma, mode: str = "reflect", truncate: float = 4.0) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter(a, sigma, mode=mode)``; sigma a number or one per axis.

    Along an axis of at most ``_MATRIX_MAX`` samples the filter is one product with a cached (n, n) matrix
    (the 1-D correlation applied to the identity: the same weights, summed in another order, so equal to
    ndimage's to round-off) -- a 32 px flat-field image every step costs microseconds, not a dozen passes."""
    out = np.asarray(a, dtype=np.float64)
    sigmas = [sigma] * out.ndim if np.ndim(sigma) == 0 else list(sigma)
    for axis, s in enumerate(sigmas):
        if s <= 1e-15:  # ndimage skips an axis whose sigma is 0
            continue
        n = out.shape[axis]
        if n > _MATRIX_MAX:
            out = correlate1d(out, gaussian_kernel1d(s, truncate), axis, mode)
            continue
        m = _filter_matrix(n, float(s), mode, float(truncate))
        if axis == out.ndim - 2 and axis > 0:  # matmul's stacked matrices: m @ out[i] filters this axis, no copy
            out = np.matmul(m, out)
        else:  # the axis first (a view for axis 0), one product, and back
            moved = np.moveaxis(out, axis, 0)
            out = np.moveaxis((m @ moved.reshape(n, -1)).reshape(moved.shape), 0, axis)
    return out


_MATRIX_MAX = 256


@functools.lru_cache(maxsize=32)
def _filter_matrix(n: int, sigma: float, mode: str, truncate: float) -> np.ndarray:
    """(n, n): ndimage's 1-D Gaussian correlation of a length-n axis as a matrix (read-only, cached)."""
    m = correlate1d(np.eye(n), gaussian_kernel1d(sigma, truncate), 0, mode)
    m.setflags(write=False)
    return m


def expit(x):
    """The logistic sigmoid, scipy.special.expit: 1 / (1 + exp(-x)), elementwise."""
    with np.errstate(over="ignore", under="ignore"):  # exp(-x) = inf for x < -709: 0, as SciPy gives, silently
        return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


__all__ = ["correlate1d", "expit", "gaussian_filter", "gaussian_kernel1d", "kmeans_plusplus"]
