"""Patch descriptors and Lloyd steps, compiled (numba): :mod:`vehicle.perception`'s arithmetic without numpy's
per-call cost.

Theory of operation: describing one canonical 32 px image is about forty small array operations
(scikit-image's rgb2lab and local_binary_pattern, numpy's gradient, five sliding-window means), so at
five images a step (the new one and the remembered ones described again) most of perception's time is
the overhead per call. :func:`describe_batch` does the same per pixel and per patch in one compiled
loop over a stack of images:

* the flat-field correction ``clip(rgb / max(flat, 1e-3) * 0.5, 0, 1)`` (skipped without a flat field);
* sRGB -> XYZ -> CIE L*a*b* (D65, 2 degree observer) with scikit-image's constants and branches;
* the grey image ``rint(255 * rgb . (0.299, 0.587, 0.114))`` as uint8 and its uniform LBP with 8
  neighbours at radius 1, written as scikit-image 0.26's ``_local_binary_pattern`` does it
  (bilinear neighbours at offsets rounded to 5 decimals, zero outside the image, ``>= centre``, and the
  uniformity count over the 7 non-circular transitions); the codes are integers and equal scikit-image's;
* ``numpy.gradient`` of L* (central inside, one-sided at the edges), the gradient magnitude;
* per patch the mean L*, a*, b*, the spread of L*, the mean gradient and the LBP code fractions.

The float features agree with the numpy path to round-off (about 1e-13 relative: sums are taken in a
different order, BLAS may fuse multiply-adds, and the cube root is three Halley steps within a few ulp of
libm's), which the tests check on random and rendered images; ``benchmarks/bench_perception.py`` measures
what that does to whole rollouts.
:func:`lloyd` is :meth:`vehicle.perception.PatchTopicModel.refine`'s iterations, with distances as
``|f|^2 - 2 f.c + |c|^2`` like the numpy path; :func:`macqueen_step` and :func:`soft_counts` are
:meth:`~vehicle.perception.PatchTopicModel._online_step`'s update and
:meth:`~vehicle.perception.PatchTopicModel.transform`'s sums of soft responsibilities (one call each instead
of a dozen numpy calls on 49 patches). Compiled on first use, cached next to this file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from corobot.vehicle.perception_numpy import GREY as _GREY
from corobot.vehicle.perception_numpy import LBP_C as _LBP_C
from corobot.vehicle.perception_numpy import LBP_R as _LBP_R
from corobot.vehicle.perception_numpy import WHITE as _WHITE
from corobot.vehicle.perception_numpy import XYZ as _XYZ


@njit(cache=True)
def _lbp_geometry(n, offsets):
    """Per row (or column) index 0..n-1 and neighbour i: floor, ceil and fraction of ``index + offsets[i]``,
    computed as scikit-image computes them per pixel (``rr = r + offset``, then floor, ceil, ``rr - floor``),
    once per image instead of once per pixel."""
    lo = np.empty((n, 8), dtype=np.int64)
    hi = np.empty((n, 8), dtype=np.int64)
    frac = np.empty((n, 8))
    for r in range(n):
        for i in range(8):
            rr = r + offsets[i]
            lo[r, i] = int(math.floor(rr))
            hi[r, i] = int(math.ceil(rr))
            frac[r, i] = rr - math.floor(rr)
    return lo, hi, frac


@njit(cache=True)
def lbp_uniform(grey, lbp_r, lbp_c):
    """(S, S) uint8 -> (S, S) int64 uniform LBP codes 0..9 (8 neighbours, radius 1), scikit-image's."""
    rows, cols = grey.shape
    # zero outside the image, as scikit-image reads it: a one-pixel border, so no read needs a bounds test
    # (radius 1: every neighbour's floor and ceil lie within one pixel of the centre)
    img = np.zeros((rows + 2, cols + 2))
    for r in range(rows):
        for c in range(cols):
            img[r + 1, c + 1] = grey[r, c]
    out = np.zeros((rows, cols), dtype=np.int64)
    tex = np.zeros(8)
    signed = np.zeros(8, dtype=np.int64)
    rlo, rhi, rfr = _lbp_geometry(rows, lbp_r)
    clo, chi, cfr = _lbp_geometry(cols, lbp_c)
    for r in range(rows):
        for c in range(cols):
            for i in range(8):
                minr, maxr, dr = rlo[r, i] + 1, rhi[r, i] + 1, rfr[r, i]
                minc, maxc, dc = clo[c, i] + 1, chi[c, i] + 1, cfr[c, i]
                if dr == 0.0 and dc == 0.0:  # a neighbour on the axes: the blend below is exactly this pixel
                    tex[i] = img[minr, minc]
                    continue
                top = (1 - dc) * img[minr, minc] + dc * img[minr, maxc]
                bottom = (1 - dc) * img[maxr, minc] + dc * img[maxr, maxc]
                tex[i] = (1 - dr) * top + dr * bottom
            centre = img[r + 1, c + 1]
            for i in range(8):
                signed[i] = 1 if tex[i] - centre >= 0 else 0
            changes = 0
            for i in range(7):
                changes += signed[i] != signed[i + 1]
            if changes <= 2:
                code = 0
                for i in range(8):
                    code += signed[i]
            else:
                code = 9
            out[r, c] = code
    return out


@njit(cache=True)
def _cbrt(x):
    """Cube root of x > 0.008856 (the Lab branch that takes one) to within a few ulp: a linear start, then
    three Halley steps (cubic convergence). Two and a half times faster than libm's cbrt, which was a
    quarter of describing an image."""
    y = 0.4 + 0.6 * x if x > 0.125 else 0.2 + 2.0 * x
    for _ in range(3):
        y3 = y * y * y
        y = y * (y3 + 2.0 * x) / (2.0 * y3 + x)
    return y


@njit(cache=True)
def _describe_one(rgb, flat, use_flat, patch, stride, scale, xyz, white, grey_w, lbp_r, lbp_c, n_lbp, out):
    s = rgb.shape[0]
    lab = np.empty((s, s, 3))
    grey = np.empty((s, s), dtype=np.uint8)
    lin = np.empty(3)
    px = np.empty(3)
    w0, w1, w2 = white[0], white[1], white[2]
    for i in range(s):
        for j in range(s):
            for k in range(3):
                v = rgb[i, j, k]
                if use_flat:
                    v = v / max(flat[i, j, k], 1e-3) * 0.5
                v = min(max(v, 0.0), 1.0)  # the correction's clip and patch_features' clip
                px[k] = v
                lin[k] = ((v + 0.055) / 1.055) ** 2.4 if v > 0.04045 else v / 12.92
            g = px[0] * grey_w[0] + px[1] * grey_w[1] + px[2] * grey_w[2]
            grey[i, j] = np.uint8(np.rint(g * 255))
            # scalars, not a per-pixel array: an allocation per pixel was a fifth of the kernel's time
            t = (lin[0] * xyz[0, 0] + lin[1] * xyz[0, 1] + lin[2] * xyz[0, 2]) / w0
            f0 = _cbrt(t) if t > 0.008856 else 7.787 * t + 16.0 / 116.0
            t = (lin[0] * xyz[1, 0] + lin[1] * xyz[1, 1] + lin[2] * xyz[1, 2]) / w1
            f1 = _cbrt(t) if t > 0.008856 else 7.787 * t + 16.0 / 116.0
            t = (lin[0] * xyz[2, 0] + lin[1] * xyz[2, 1] + lin[2] * xyz[2, 2]) / w2
            f2 = _cbrt(t) if t > 0.008856 else 7.787 * t + 16.0 / 116.0
            lab[i, j, 0] = 116.0 * f1 - 16.0
            lab[i, j, 1] = 500.0 * (f0 - f1)
            lab[i, j, 2] = 200.0 * (f1 - f2)
    codes = lbp_uniform(grey, lbp_r, lbp_c)
    grad = np.empty((s, s))
    for i in range(s):
        for j in range(s):
            if i == 0:
                gy = lab[1, j, 0] - lab[0, j, 0]
            elif i == s - 1:
                gy = lab[s - 1, j, 0] - lab[s - 2, j, 0]
            else:
                gy = (lab[i + 1, j, 0] - lab[i - 1, j, 0]) / 2.0
            if j == 0:
                gx = lab[i, 1, 0] - lab[i, 0, 0]
            elif j == s - 1:
                gx = lab[i, s - 1, 0] - lab[i, s - 2, 0]
            else:
                gx = (lab[i, j + 1, 0] - lab[i, j - 1, 0]) / 2.0
            grad[i, j] = math.hypot(gx, gy)
    side = (s - patch) // stride + 1
    area = float(patch * patch)
    hist = np.zeros(n_lbp)
    for a in range(side):
        for b in range(side):
            p = a * side + b
            sl = sa = sb = sl2 = sg = 0.0
            hist[:] = 0.0
            for i in range(a * stride, a * stride + patch):
                for j in range(b * stride, b * stride + patch):
                    sl += lab[i, j, 0]
                    sa += lab[i, j, 1]
                    sb += lab[i, j, 2]
                    sl2 += lab[i, j, 0] ** 2
                    sg += grad[i, j]
                    hist[min(codes[i, j], n_lbp - 1)] += 1.0
            ml = sl / area
            out[p, 0] = ml * scale[0]
            out[p, 1] = sa / area * scale[1]
            out[p, 2] = sb / area * scale[2]
            out[p, 3] = math.sqrt(max(sl2 / area - ml**2, 0.0)) * scale[3]
            out[p, 4] = sg / area * scale[4]
            for h in range(n_lbp):
                out[p, 5 + h] = hist[h] / area * scale[5 + h]


@njit(cache=True)
def _describe_stack(stack, flat, use_flat, patch, stride, scale, xyz, white, grey_w, lbp_r, lbp_c, n_lbp):
    m, s = stack.shape[0], stack.shape[1]
    side = (s - patch) // stride + 1
    out = np.empty((m, side * side, 5 + n_lbp))
    for i in range(m):
        _describe_one(stack[i], flat, use_flat, patch, stride, scale, xyz, white, grey_w, lbp_r, lbp_c, n_lbp, out[i])
    return out


def describe_batch(
    stack: np.ndarray, flat: np.ndarray | None, patch_px: int, stride_px: int, scale: np.ndarray
) -> np.ndarray:
    """(m, S, S, 3) float RGB in [0, 1] -> (m, n_patches, 5 + N_LBP) descriptors times ``scale``.

    ``flat``: (S, S, 3) the flat-field estimate (its running mean) to divide out, or None.
    """
    stack = np.ascontiguousarray(stack, dtype=np.float64)
    use_flat = flat is not None
    flat = np.ascontiguousarray(flat, dtype=np.float64) if use_flat else np.ones((1, 1, 3))
    return _describe_stack(
        stack,
        flat,
        use_flat,
        int(patch_px),
        int(stride_px),
        np.ascontiguousarray(scale, dtype=np.float64),
        _XYZ,
        _WHITE,
        _GREY,
        _LBP_R,
        _LBP_C,
        len(scale) - 5,
    )


@njit(cache=True)
def _nearest(sample, sq, centres):
    n, k = sample.shape[0], centres.shape[0]
    csq = np.zeros(k)
    for j in range(k):
        csq[j] = (centres[j] ** 2).sum()
    labels = np.empty(n, dtype=np.int64)
    nf = sample.shape[1]
    # four patches at a time: four independent sums in flight instead of one chain of dependent adds
    # (each dot product still adds its nf terms in feature order: the same bits as one at a time)
    n4 = n - n % 4
    for i in range(0, n4, 4):
        b0 = b1 = b2 = b3 = np.inf
        a0 = a1 = a2 = a3 = 0
        for j in range(k):
            t0 = t1 = t2 = t3 = 0.0
            for f in range(nf):
                c = centres[j, f]
                t0 += sample[i, f] * c
                t1 += sample[i + 1, f] * c
                t2 += sample[i + 2, f] * c
                t3 += sample[i + 3, f] * c
            d = sq[i] - 2 * t0 + csq[j]
            if d < b0:
                b0, a0 = d, j
            d = sq[i + 1] - 2 * t1 + csq[j]
            if d < b1:
                b1, a1 = d, j
            d = sq[i + 2] - 2 * t2 + csq[j]
            if d < b2:
                b2, a2 = d, j
            d = sq[i + 3] - 2 * t3 + csq[j]
            if d < b3:
                b3, a3 = d, j
        labels[i], labels[i + 1], labels[i + 2], labels[i + 3] = a0, a1, a2, a3
    for i in range(n4, n):
        best, arg = np.inf, 0
        for j in range(k):
            dot = 0.0
            for f in range(nf):
                dot += sample[i, f] * centres[j, f]
            d = sq[i] - 2 * dot + csq[j]
            if d < best:
                best, arg = d, j
        labels[i] = arg
    return labels


@njit(cache=True)
def nearest(features, centres):
    """(n, F) rows, (k, F) centres -> (n,) each row's nearest centre, the first minimum of
    ``|f|^2 - 2 f.c + |c|^2`` (the numpy path's expansion; the dot in feature order, not BLAS's)."""
    sq = np.empty(features.shape[0])
    for i in range(features.shape[0]):
        sq[i] = (features[i] ** 2).sum()
    return _nearest(features, sq, centres)


@njit(cache=True)
def lloyd(sample, centres, n_iter):
    """``n_iter`` Lloyd iterations from ``centres`` (k, F) over ``sample`` (n, F); returns (centres, labels)
    with labels the nearest centre of each patch under the final centres. An empty centre stays put."""
    centres = centres.copy()
    k, nf = centres.shape
    sq = np.empty(sample.shape[0])
    for i in range(sample.shape[0]):
        sq[i] = (sample[i] ** 2).sum()
    for _ in range(n_iter):
        labels = _nearest(sample, sq, centres)
        sums = np.zeros((k, nf))
        sizes = np.zeros(k)
        for i in range(sample.shape[0]):
            sizes[labels[i]] += 1
            for f in range(nf):
                sums[labels[i], f] += sample[i, f]
        for j in range(k):
            if sizes[j] > 0:
                for f in range(nf):
                    centres[j, f] = sums[j, f] / sizes[j]
    return centres, _nearest(sample, sq, centres)


@njit(cache=True)
def _sq_dist(features, centres, sq, csq, out):
    """out[i, j] = |f_i|^2 - 2 f_i . c_j + |c_j|^2, the numpy path's expansion (dot summed in feature order)."""
    n, k, nf = features.shape[0], centres.shape[0], centres.shape[1]
    for i in range(n):
        for j in range(k):
            dot = 0.0
            for f in range(nf):
                dot += features[i, f] * centres[j, f]
            out[i, j] = sq[i] - 2 * dot + csq[j]


@njit(cache=True)
def _row_sq(a):
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        s = 0.0
        for f in range(a.shape[1]):
            s += a[i, f] * a[i, f]
        out[i] = s
    return out


@njit(cache=True)
def soft_counts(features, centres, temperature, n_per_image):
    """(m * n, F) descriptors, (k, F) centres -> (m, k) per-image sums of the patches' soft responsibilities
    ``softmax(-(d2 - min d2) / temperature)``: :meth:`vehicle.perception.PatchTopicModel.transform`'s sums."""
    n, k = features.shape[0], centres.shape[0]
    d2 = np.empty((n, k))
    _sq_dist(features, centres, _row_sq(features), _row_sq(centres), d2)
    m = n // n_per_image
    counts = np.zeros((m, k))
    r = np.empty(k)
    for i in range(n):
        lo = d2[i, 0]
        for j in range(1, k):
            lo = min(lo, d2[i, j])
        total = 0.0
        for j in range(k):
            r[j] = math.exp(-(d2[i, j] - lo) / temperature)
            total += r[j]
        img = i // n_per_image
        for j in range(k):
            counts[img, j] += r[j] / total
    return counts


@njit(cache=True)
def macqueen_step(features, centres, counts, count_cap):
    """One image's MacQueen update in place (:meth:`vehicle.perception.PatchTopicModel._online_step`): every
    patch's nearest centre (under the centres before the update) moves towards the mean of its patches by
    their number over the centre's capped count."""
    n, k, nf = features.shape[0], centres.shape[0], centres.shape[1]
    d2 = np.empty((n, k))
    _sq_dist(features, centres, _row_sq(features), _row_sq(centres), d2)
    nearest = np.empty(n, dtype=np.int64)
    for i in range(n):
        best, arg = d2[i, 0], 0
        for j in range(1, k):
            if d2[i, j] < best:
                best, arg = d2[i, j], j
        nearest[i] = arg
    total = np.zeros((k, nf))
    size = np.zeros(k)
    for i in range(n):
        size[nearest[i]] += 1
        for f in range(nf):
            total[nearest[i], f] += features[i, f]
    for j in range(k):
        if size[j] > 0:
            counts[j] = min(counts[j] + size[j], count_cap)
            for f in range(nf):
                centres[j, f] += (total[j, f] / size[j] - centres[j, f]) * size[j] / counts[j]
