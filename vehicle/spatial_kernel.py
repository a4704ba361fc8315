"""The spatial model's per-observation kernel update, compiled (numba): :meth:`vehicle.spatial.SpatialTopicModel._bump`
without numpy's per-call cost (a dozen small array operations a step on a 25 x 25 window).

Theory of operation: adding (or removing) one cell's kernel is, for every cell (a, b) of the window within
the kernel's radius, ``smooth[a, b, k] += (sign * (wx[a] * wy[b])) * value[k]`` -- evaluated in the order
numpy evaluates ``window += sign * (wx[:, None, None] * wy[None, :, None]) * value``, so the sums are the
same bits. It returns the window's flat cell indices, row by row, as the numpy path's meshgrid does.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def bump(smooth, kernel, radius, ix, iy, value, sign):
    """smooth (nx, ny, K+1) in place; returns the flat indices (ix' * ny + iy') of the cells it changed."""
    nx, ny, kk = smooth.shape
    x0, x1 = max(0, ix - radius), min(nx, ix + radius + 1)
    y0, y1 = max(0, iy - radius), min(ny, iy + radius + 1)
    out = np.empty((x1 - x0) * (y1 - y0), dtype=np.int64)
    n = 0
    for a in range(x0, x1):
        wa = kernel[a - ix + radius]
        for b in range(y0, y1):
            w = sign * (wa * kernel[b - iy + radius])
            for k in range(kk):
                smooth[a, b, k] += w * value[k]
            out[n] = a * ny + b
            n += 1
    return out
