"""The words model's steps, compiled (numba), for the study (``implementation="compiled"``):
:meth:`vehicle.perception_words.WordTopicModel._infer` for one-word tokens (``token="word"``, the default)
bit for bit, without numpy's cost per call, and the steps around it that ran as numpy calls per image.

Theory of operation: one sweep over an image's ~150 tokens and 10 topics is a dozen numpy calls on
(150, 10) arrays, and a study step makes about 43 of them (10 sweeps for the new image, 6 for each of
the refreshed ones), so the numpy path's time is mostly the overhead per call. The kernels here make the
same floating-point operations in the same order, so their results are the numpy path's bits, not just
its values to round-off (equal exactly with this machine's numpy, replayed study units equal record for
record; the tests allow 1e-12, as another numpy build may order a sum otherwise):

* :func:`cvb0_sweeps`: each responsibility is
  ``(max(n_i - g, 0) + a) * ((max(n_wk - g, 0) + beta) / (max(n_tk - g, 0) + V beta))``, the operations
  of the numpy expression one by one (numba contracts no multiply-add without fastmath); a row's sum is
  numpy's pairwise sum (``pairwise_sum`` in numpy's loops: 8 partial sums for 8 to 128 terms, a plain
  loop below 8), which ``p.sum(1)`` uses along a contiguous axis;
* :func:`move_counts`: the counts move as ``np.bincount``'s weighted sum does (token by token into a
  zeroed array, then added), and the image's topic counts are ``g.sum(0)``: token by token from zero;
* :func:`return_unborn`: an unborn topic's mass back to the active topics (``_without`` and its move);
* :func:`infer_image`: a whole inference in one call -- the spatial prior (``lambda * np.mean`` of the
  neighbours' counts: rows summed in order, then divided), the offered topic, the sweeps, the birth or the
  returned mass, and the dead-topic test ``(active & (n_tk.max(0) < 0.5)).any()``;
* :func:`rewrite_counts`: a re-described image's two count moves (``set_words``);
* :func:`one_word_index`: an image's one-word index (``_single_words``).

The codebooks' nearest centres are :func:`vehicle.perception_kernel.nearest` (through
:meth:`vehicle.perception.PatchTopicModel._nearest`), whose dot products go in feature order, not BLAS's:
a word can differ from the numpy path's only where two centres are within round-off of a patch.

Compiled on first use, cached next to this file; only the study uses it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

MAX_TOPICS = 128  # numpy sums up to 128 terms in one block; beyond, it recurses (the numpy path runs then)


@njit(cache=True)
def _pairwise_sum(a, n):
    """numpy's pairwise summation of ``a[:n]``, n <= MAX_TOPICS, term for term (no recursion: numba's
    cache and recursive functions do not mix)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - (n % 8):
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


@njit(cache=True)
def _nonneg(x):
    """``np.maximum(x, 0.0)`` up to the sign of a zero (x when x >= 0 or NaN, else 0); a zero's sign never
    reaches a result here: a positive prior or beta is added to it next."""
    if x >= 0.0 or x != x:
        return x
    return 0.0


@njit(cache=True)
def cvb0_sweeps(n_wk, n_tk, wid, ty, vbeta, g, n_i, a, offered, beta, n_iter):
    """``n_iter`` CVB0 sweeps over one image's tokens: returns (gamma (T, K), the image's topic counts (K,)).

    ``n_wk`` (V, K) and ``n_tk`` (types, K) are the counts, moved in place; ``wid`` (T,) each token's word
    id, ``ty`` (T,) its type, ``vbeta`` (T,) its type's vocabulary size times ``beta``; ``g`` (T, K) the
    image's responsibilities and ``n_i`` (K,) their sums (not written to); ``a`` (K,) the mixture prior;
    ``offered`` (K,) the topics a token may take.
    """
    n_tok, k = g.shape
    flat = np.empty(k)  # one row of p at a time, for the pairwise sum
    for _ in range(n_iter):
        p = np.empty((n_tok, k))
        for t in range(n_tok):
            w, m, vb = wid[t], ty[t], vbeta[t]
            for j in range(k):
                if offered[j]:
                    gj = g[t, j]
                    num = _nonneg(n_wk[w, j] - gj) + beta
                    den = _nonneg(n_tk[m, j] - gj) + vb
                    p[t, j] = (_nonneg(n_i[j] - gj) + a[j]) * (num / den)
                else:
                    p[t, j] = 0.0
                flat[j] = p[t, j]
            s = _pairwise_sum(flat, k)
            for j in range(k):
                p[t, j] = p[t, j] / s
        move_counts(n_wk, n_tk, wid, ty, p - g)
        g = p
        n_i = _column_sums(g)
    return g, n_i


@njit(cache=True)
def _column_sums(g):
    """``g.sum(0)``: token by token from zero."""
    n_i = np.zeros(g.shape[1])
    for t in range(g.shape[0]):
        for j in range(g.shape[1]):
            n_i[j] += g[t, j]
    return n_i


@njit(cache=True)
def move_counts(n_wk, n_tk, wid, ty, delta):
    """``n_wk[wid] += delta`` and ``n_tk[ty] += delta``, repeated rows adding up, as ``_move``'s weighted
    bincounts do: token by token into zeroed arrays, then added to the counts."""
    k = delta.shape[1]
    acc_w = np.zeros(n_wk.shape)
    acc_t = np.zeros(n_tk.shape)
    for t in range(delta.shape[0]):
        for j in range(k):
            acc_w[wid[t], j] += delta[t, j]
            acc_t[ty[t], j] += delta[t, j]
    for v in range(n_wk.shape[0]):
        for j in range(k):
            n_wk[v, j] += acc_w[v, j]
    for v in range(n_tk.shape[0]):
        for j in range(k):
            n_tk[v, j] += acc_t[v, j]


@njit(cache=True)
def return_unborn(n_wk, n_tk, wid, ty, g, active):
    """The mass an offered topic took back to the active topics, as ``_without(g, ~active)`` and its ``_move``
    do: each row's inactive topics zeroed and the row renormalised by its pairwise sum (uniform over the
    active topics if nothing is left); the counts moved by the change. Returns the new gamma."""
    n_tok, k = g.shape
    n_active = 0
    for j in range(k):
        if active[j]:
            n_active += 1
    p = np.empty((n_tok, k))
    flat = np.empty(k)
    for t in range(n_tok):
        for j in range(k):
            p[t, j] = g[t, j] if active[j] else 0.0
            flat[j] = p[t, j]
        s = _pairwise_sum(flat, k)
        for j in range(k):
            if s > 0:
                p[t, j] = p[t, j] / s
            else:
                p[t, j] = (1.0 if active[j] else 0.0) / max(n_active, 1)
    move_counts(n_wk, n_tk, wid, ty, p - g)
    return p


@njit(cache=True)
def infer_image(
    n_wk,
    n_tk,
    wid,
    ty,
    vbeta,
    g,
    nbr_counts,
    active,
    topic_alpha,
    neighbour_weight,
    new_topic,
    birth_tokens,
    beta,
    n_iter,
):
    """:meth:`vehicle.perception_words.WordTopicModel._infer` for one image of one-word tokens, in one call:
    the prior from ``nbr_counts`` (its neighbours' topic counts, a row each), the offered unborn topic, the
    sweeps (:func:`cvb0_sweeps`), the birth or the unborn mass returned (:func:`return_unborn`). ``active``
    is updated in place. Returns (gamma, the image's topic counts, born, whether a topic is now dead)."""
    k = g.shape[1]
    nbr = np.zeros(k)
    n_nbrs = nbr_counts.shape[0]
    if n_nbrs > 0 and neighbour_weight != 0:  # lambda * np.mean(rows, axis=0): rows summed in order, / n
        for r in range(n_nbrs):
            for j in range(k):
                nbr[j] += nbr_counts[r, j]
        for j in range(k):
            nbr[j] = neighbour_weight * (nbr[j] / n_nbrs)
    a = np.empty(k)
    offered = active.copy()
    newborn = -1
    any_active = False
    for j in range(k):
        a[j] = (topic_alpha if active[j] else 0.0) + nbr[j]
        if active[j]:
            any_active = True
        elif newborn < 0:
            newborn = j
    if newborn >= 0:
        offered[newborn] = True
        a[newborn] += new_topic
    g, n_i = cvb0_sweeps(n_wk, n_tk, wid, ty, vbeta, g, _column_sums(g), a, offered, beta, n_iter)
    born = False
    if newborn >= 0:
        if n_i[newborn] >= birth_tokens or not any_active:  # the first topic is always born
            active[newborn] = True
            born = True
        elif n_i[newborn] > 0:  # not born: its mass goes back to the active topics
            g = return_unborn(n_wk, n_tk, wid, ty, g, active)
    dead = False
    for j in range(k):
        if active[j]:
            top = n_tk[0, j]
            for m in range(1, n_tk.shape[0]):
                top = max(top, n_tk[m, j])
            dead = dead or top < 0.5
    return g, _column_sums(g), born, dead


@njit(cache=True)
def one_word_index(words):
    """(T, n_types) words, -1 where a token has none of that type -> (ok, word ids (T,), types (T,)): ok when
    every token has exactly one word, as :meth:`vehicle.perception_words.WordTopicModel._single_words` finds
    (``w.max(1)`` and ``argmax`` of the present mask)."""
    n, types = words.shape
    wid = np.empty(n, dtype=np.int64)
    ty = np.empty(n, dtype=np.int64)
    for t in range(n):
        count = 0
        for m in range(types):
            if words[t, m] >= 0:
                if count == 0:
                    ty[t] = m
                count += 1
        if count != 1:
            return False, wid, ty
        wid[t] = words[t, ty[t]]
    return True, wid, ty


@njit(cache=True)
def rewrite_counts(n_wk, n_tk, old_wid, old_ty, new_wid, new_ty, g):
    """An image's tokens re-read: their responsibilities ``g`` leave the old words' counts and join the new
    words', as :meth:`vehicle.perception_words.WordTopicModel.set_words`'s two moves do (the same bits)."""
    move_counts(n_wk, n_tk, old_wid, old_ty, -g)
    move_counts(n_wk, n_tk, new_wid, new_ty, g)
