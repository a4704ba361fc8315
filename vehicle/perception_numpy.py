"""Patch descriptors and the canonical resize in vectorised numpy: perception onboard without numba,
scikit-image or SciPy.

Theory of operation: :mod:`vehicle.perception_kernel` (numba) describes a stack of canonical images
pixel by pixel in a compiled loop; loading numba and LLVM costs the vehicle about 90 MB of resident
memory, more than the rest of the process. This module does the same arithmetic on whole arrays, a
stack of images at a time, so its cost per step is a few dozen numpy calls however many images the step
describes (``implementation="numpy"`` in :class:`vehicle.perception.PerceptionConfig`, the vehicle
process's default):

* the flat-field correction, sRGB -> CIE L*a*b* (scikit-image's constants and branches) and the grey
  image, operation for operation as the kernel writes them;
* the uniform LBP (8 neighbours, radius 1): each neighbour's position ``r + dr``, its floor and
  fraction, the bilinear sample with zero outside, all per pixel as the kernel (and scikit-image)
  computes them, so the integer codes are the kernel's;
* ``numpy.gradient`` of L* and its magnitude;
* the patch sums taken as two passes of offsets, the rows' then the columns' (separable: 2 x 8 adds
  of whole arrays rather than 64), equal to the kernel's pixel-by-pixel sums to round-off, and the LBP
  counts exactly.

So the features equal the kernel's to round-off (the tests: codes exactly, floats within 1e-12
relative). :func:`resize` is scikit-image's
``resize(rgb, (px, px), order=1, anti_aliasing=True, mode="reflect")``: a Gaussian of sigma
``(factor - 1) / 2`` with ndimage's ``mirror`` boundary, then linear interpolation at the output pixel
centres (``grid_mode``), both applied as one cached (px, n) matrix per axis: equal to scikit-image's to
a few ulp (the tests allow 1e-12).
"""

from __future__ import annotations

import functools

import numpy as np

from corobot.vehicle.numpy_ops import correlate1d, gaussian_kernel1d

# sRGB -> XYZ (D65) and the white point, scikit-image's; the grey weights; shared with perception_kernel
XYZ = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]])
WHITE = np.array([0.95047, 1.0, 1.08883])
GREY = np.array([0.299, 0.587, 0.114])
# LBP neighbour offsets (rows, cols) as scikit-image rounds them
LBP_R = np.round(-1.0 * np.sin(2 * np.pi * np.arange(8, dtype=np.float64) / 8), 5)
LBP_C = np.round(1.0 * np.cos(2 * np.pi * np.arange(8, dtype=np.float64) / 8), 5)


def resize(rgb: np.ndarray, px: int) -> np.ndarray:
    """(H, W, 3) float -> (px, px, 3): skimage.transform.resize(order=1, anti_aliasing=True, mode="reflect").

    Both steps, the Gaussian and the linear interpolation, are linear and act on rows and columns apart, so
    the resize is ``R @ image @ C.T`` per channel with R (px, H) and C (px, W) built once per size (cached):
    two small matrix products in place of a dozen whole-image passes, equal to ndimage's order of operations
    to round-off (a few ulp; the canonical image is then rounded to float32 anyway).
    """
    rgb = np.asarray(rgb, dtype=np.float64)
    rows, cols = _resize_matrix(rgb.shape[0], px), _resize_matrix(rgb.shape[1], px)
    h, w, c = rgb.shape
    zoomed = (rows @ rgb.reshape(h, w * c)).reshape(px, w, c)  # the rows: (px, W, 3)
    zoomed = np.matmul(cols, zoomed)  # then each output row's columns: (px, px, 3)
    return np.clip(zoomed, rgb.min(), rgb.max())  # scikit-image clips to the input's range (a no-op for order 1)


@functools.lru_cache(maxsize=16)
def _resize_matrix(n: int, px: int) -> np.ndarray:
    """(px, n): one axis of the resize as a matrix -- ndimage's Gaussian of sigma ``max(0, (n / px - 1) / 2)``
    (mirror boundary), read at the two linear-interpolation taps of each output pixel and weighted."""
    sigma = max(0.0, (n / px - 1) / 2)
    eye = np.eye(n)
    out = np.zeros((px, n))
    for at, weight in _linear_taps(n, px):
        out += _blur(eye, sigma, 0, at) * weight[:, None]
    out.setflags(write=False)  # cached: shared by every call
    return out


def _blur(a: np.ndarray, sigma: float, axis: int, at: np.ndarray) -> np.ndarray:
    """ndimage's Gaussian of ``a`` along ``axis`` (mirror boundary) at the indices ``at``; none for sigma 0."""
    if sigma > 1e-15:  # ndimage skips an axis whose sigma is 0
        return correlate1d(a, gaussian_kernel1d(sigma), axis, "mirror", at=at)
    return a.take(at, axis)


def _linear_taps(n: int, n_out: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(indices, weights)] of the two taps of linear interpolation at ndimage's grid-mode coordinates
    ``(o + 0.5) * n / n_out - 0.5``: a negative coordinate mirrors about 0 (upscaling), and a tap past
    either end mirrors about the edge sample (ndimage's ``mirror``)."""
    x = (np.arange(n_out) + 0.5) * (n / n_out) - 0.5
    x = np.where(x < 0, -x, x)
    i0 = np.floor(x).astype(int)
    t = x - i0
    return [(_mirror(i0, n), 1.0 - t), (_mirror(i0 + 1, n), t)]


def _mirror(i: np.ndarray, n: int) -> np.ndarray:
    if n == 1:
        return np.zeros_like(i)
    period = 2 * n - 2
    i = np.mod(i, period)
    return np.where(i >= n, period - i, i)


def describe_batch(
    stack: np.ndarray, flat: np.ndarray | None, patch_px: int, stride_px: int, scale: np.ndarray
) -> np.ndarray:
    """(m, S, S, 3) float RGB in [0, 1] -> (m, n_patches, 5 + N_LBP) descriptors times ``scale``.

    ``flat``: (S, S, 3) the flat-field estimate to divide out, or None. perception_kernel's describe_batch.
    """
    m, s = np.shape(stack)[:2]
    v = np.moveaxis(np.asarray(stack, dtype=np.float64), -1, 0)  # (3, m, S, S): each channel contiguous below
    if flat is not None:
        v = v / np.maximum(np.moveaxis(np.asarray(flat, dtype=np.float64), -1, 0)[:, None], 1e-3) * 0.5
    v = np.minimum(np.maximum(v, 0.0), 1.0)  # a new, contiguous array
    lin = np.where(v > 0.04045, ((v + 0.055) / 1.055) ** 2.4, v / 12.92)
    grey = np.rint((v[0] * GREY[0] + v[1] * GREY[1] + v[2] * GREY[2]) * 255).astype(np.uint8)
    f = []
    for k in range(3):
        t = (lin[0] * XYZ[k, 0] + lin[1] * XYZ[k, 1] + lin[2] * XYZ[k, 2]) / WHITE[k]
        f.append(np.where(t > 0.008856, np.cbrt(t), 7.787 * t + 16.0 / 116.0))
    L = 116.0 * f[1] - 16.0
    a = 500.0 * (f[0] - f[1])
    b = 200.0 * (f[1] - f[2])
    n_lbp = len(scale) - 5
    codes = lbp_uniform(grey)
    gy, gx = np.gradient(L, axis=(1, 2))
    grad = np.hypot(gx, gy)
    side = (s - patch_px) // stride_px + 1
    # (5, m, side, side) float sums and (n_lbp, m, side, side) integer counts, channel first (contiguous)
    sums = _patch_sums(np.stack([L, a, b, L**2, grad]), patch_px, stride_px, side)
    bins = np.minimum(codes, n_lbp - 1)  # codes past the histogram fall in its last bin
    counts = _patch_sums(
        (bins == np.arange(n_lbp, dtype=bins.dtype)[:, None, None, None]).view(np.uint8),
        patch_px,
        stride_px,
        side,
        dtype=np.int32,
    )
    area = float(patch_px * patch_px)
    ml = sums[0] / area
    out = np.empty((m, side, side, 5 + n_lbp))
    out[..., 0] = ml * scale[0]
    out[..., 1] = sums[1] / area * scale[1]
    out[..., 2] = sums[2] / area * scale[2]
    out[..., 3] = np.sqrt(np.maximum(sums[3] / area - ml**2, 0.0)) * scale[3]
    out[..., 4] = sums[4] / area * scale[4]
    out[..., 5:] = np.moveaxis(counts, 0, -1) / area * np.asarray(scale[5:])
    return out.reshape(m, side * side, 5 + n_lbp)


def _patch_sums(channels: np.ndarray, patch_px: int, stride_px: int, side: int, dtype=None) -> np.ndarray:
    """(C, m, S, S) -> (C, m, side, side): the sum over each patch_px square every stride_px. Separable: the
    rows' offsets first, then the columns' (2 x patch_px whole-array adds in place of patch_px ** 2); float
    sums equal the kernel's pixel-by-pixel order to round-off, integer counts exactly."""
    end = stride_px * (side - 1) + 1
    rows = channels[:, :, 0:end:stride_px].astype(dtype or channels.dtype)
    for i in range(1, patch_px):
        rows += channels[:, :, i : i + end : stride_px]
    sums = rows[..., 0:end:stride_px].copy()
    for j in range(1, patch_px):
        sums += rows[..., j : j + end : stride_px]
    return sums


@functools.cache
def _lbp_axis(n: int, offsets: tuple[float, ...]) -> list[tuple[int, int, np.ndarray]]:
    """Per neighbour along one axis of length n: (floor shift, ceil shift) into the image padded by one,
    and the fraction ``x - floor(x)`` of each position ``x = index + offset`` (as the kernel computes it,
    per index: ``x - floor(x)`` is not ``offset - floor(offset)`` to the last bit)."""
    out = []
    idx = np.arange(n, dtype=np.float64)
    for off in offsets:
        x = idx + off
        lo, hi = np.floor(x), np.ceil(x)
        shift_lo, shift_hi = lo - idx, hi - idx
        assert (shift_lo == shift_lo[0]).all() and (shift_hi == shift_hi[0]).all(), "radius 1: a constant shift"
        frac = x - lo
        frac.setflags(write=False)  # cached: shared by every call
        out.append((int(shift_lo[0]) + 1, int(shift_hi[0]) + 1, frac))
    return out


def lbp_uniform(grey: np.ndarray) -> np.ndarray:
    """(..., S, S) uint8 -> int64 uniform LBP codes 0..9 (8 neighbours, radius 1): the kernel's, scikit-image's."""
    img = np.asarray(grey, dtype=np.float64)
    rows, cols = img.shape[-2:]
    padded = np.zeros(img.shape[:-2] + (rows + 2, cols + 2))  # zero outside the image
    padded[..., 1:-1, 1:-1] = img
    signed = []
    for (r0, r1, dr), (c0, c1, dc) in zip(_lbp_axis(rows, tuple(LBP_R)), _lbp_axis(cols, tuple(LBP_C))):
        dr = dr[:, None]
        # the four corners are the image shifted by floor / ceil of the offset: slices of the padded image
        tl = padded[..., r0 : r0 + rows, c0 : c0 + cols]
        if r0 == r1 and c0 == c1:  # an axis-aligned neighbour: fractions 0, the bilinear sample is tl exactly
            signed.append(tl - img >= 0)
            continue
        tr = padded[..., r0 : r0 + rows, c1 : c1 + cols]
        bl = padded[..., r1 : r1 + rows, c0 : c0 + cols]
        br = padded[..., r1 : r1 + rows, c1 : c1 + cols]
        top = (1 - dc) * tl + dc * tr
        bottom = (1 - dc) * bl + dc * br
        signed.append((1 - dr) * top + dr * bottom - img >= 0)
    pattern = np.zeros(img.shape, dtype=np.uint8)  # neighbour k's sign as bit k: the pattern, 0..255
    for k, bit in enumerate(signed):
        pattern |= bit.view(np.uint8) << k
    return _UNIFORM_CODE[pattern]


def _uniform_codes() -> np.ndarray:
    """(256,) int64: an 8-bit sign pattern's uniform LBP code -- the number of set bits where the pattern
    changes at most twice between neighbours 0..7 (not cyclically, as scikit-image counts), else 9."""
    bits = (np.arange(256)[:, None] >> np.arange(8)) & 1
    changes = (bits[:, 1:] != bits[:, :-1]).sum(1)
    codes = np.where(changes <= 2, bits.sum(1), 9).astype(np.int64)
    codes.setflags(write=False)
    return codes


_UNIFORM_CODE = _uniform_codes()


def lloyd(sample: np.ndarray, centres: np.ndarray, n_iter: int) -> tuple[np.ndarray, np.ndarray]:
    """perception_kernel's ``lloyd``: ``n_iter`` Lloyd iterations from ``centres`` (k, F) over ``sample``
    (n, F); returns (centres, labels under the final centres). An empty centre stays put.

    The kernel's sums are sequential (over features for a dot product, over patches in order for a
    centre's sum), and so are these: column by column, and ``bincount``'s pass in index order."""
    sample = np.asarray(sample, dtype=np.float64)
    centres = np.array(centres, dtype=np.float64)
    k, nf = centres.shape
    sq = _sequential_sq(sample)
    columns = np.ascontiguousarray(sample.T)  # (F, n): each feature's column contiguous
    labels = np.zeros(len(sample), dtype=np.int64)
    for _ in range(n_iter):
        labels = _nearest(columns, sq, centres)
        sizes = np.bincount(labels, minlength=k).astype(np.float64)
        for f in range(nf):
            sums = np.bincount(labels, weights=sample[:, f], minlength=k)
            filled = sizes > 0
            centres[filled, f] = sums[filled] / sizes[filled]
    return centres, _nearest(columns, sq, centres)


def _sequential_sq(a: np.ndarray) -> np.ndarray:
    """(n, F) -> (n,) sum of squares over F, summed left to right (numpy's sum is pairwise)."""
    out = a[:, 0] * a[:, 0]
    for f in range(1, a.shape[1]):
        out = out + a[:, f] * a[:, f]
    return out


def _nearest(columns: np.ndarray, sq: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """The kernel's nearest centre of each patch (``columns`` (F, n)): d = |s|^2 - 2 s.c + |c|^2 with the
    dot summed left to right, the first minimum. Laid out (k, n) so each step is one contiguous pass."""
    dot = np.multiply.outer(centres[:, 0], columns[0])
    term = np.empty_like(dot)
    for f in range(1, len(columns)):
        np.multiply.outer(centres[:, f], columns[f], out=term)
        dot += term
    dot *= -2.0
    dot += sq[None]
    dot += _sequential_sq(centres)[:, None]
    return dot.argmin(0)
