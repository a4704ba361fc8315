"""The planner's trajectory sampler, compiled (numba): the reference arithmetic, bit for bit, without numpy's
per-call cost.

Theory of operation: :meth:`vehicle.planner.Planner.sample_reference` is the
plain statement of the paper's planner in numpy. A planning step there is a
few dozen array operations on arrays of 50 x 25, so most of its time is
numpy's overhead per call, 300 times a rollout. This module does the same
arithmetic one sequence and one primitive at a time, in a compiled loop:

* far from every edge (the start more than a whole trajectory from each
  edge) every primitive is admissible: the heading is ``heading + cumsum of
  the relative angles`` and the position ``start + cumsum of the unit steps``,
  summed in the same order as numpy's ``cumsum`` (left to right);
* otherwise primitive by primitive: ``end = p + L * (cos, sin)(head + rel)``
  decides admissibility, the uniform picks among the admissible ones as
  :meth:`Planner._draw` does, a sequence facing out of a corner turns back,
  and one that cannot even do that stays put. The admissibility test is
  skipped for a sequence whose primitive starts more than ``L`` (+1e-9, for
  rounding) from every edge: there all 13 are admissible, and the pick is
  the one the test would have made;
* ``counted`` marks each row's first meeting with an unvisited cell.

The same inputs go through the same IEEE operations (``cos`` and ``sin`` are
the C library's in both numpy and numba on x86-64 without AVX-512, checked by
the tests against the reference over hundreds of random poses), so the
trajectories are the reference's to the last bit; the random uniforms are
still drawn by the caller's numpy Generator, so its stream is unchanged.

Compiled on first use and cached next to this file (``cache=True``); a worker
process loads the cache in milliseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _inside(x: float, y: float, nx: int, ny: int) -> bool:
    return x >= -0.5 and x < nx - 0.5 and y >= -0.5 and y < ny - 0.5


@njit(cache=True)
def draw(ok: np.ndarray, u: float) -> int:
    """Index of the True that uniform ``u`` picks in ``ok`` (P,) (floor(u * count)-th), -1 if none:
    :meth:`vehicle.planner.Planner._draw` for one row, including its answer 0 if u * count rounds up."""
    count = 0
    for p in range(ok.size):
        if ok[p]:
            count += 1
    if count == 0:
        return -1
    target = int(math.floor(u * count))
    seen = 0
    for p in range(ok.size):
        if ok[p]:
            if seen == target:
                return p
            seen += 1
    return 0


@njit(cache=True)
def sample(
    x: float, y: float, heading: float, nx: int, ny: int, rel: np.ndarray, L: int, u: np.ndarray, visited: np.ndarray
):
    """(positions (K, S*L, 2), headings (K, S*L), cells (K, S*L), counted (K, S*L)) from uniforms u (K, S)."""
    K, S = u.shape
    P = rel.size
    n = S * L
    positions = np.empty((K, n, 2))
    headings = np.empty((K, n))
    fL = float(L)
    reach = L * S + 0.5
    if reach <= x < nx - 0.5 - reach and reach <= y < ny - 0.5 - reach:
        for k in range(K):
            turned = 0.0
            ax = 0.0
            ay = 0.0
            for s in range(S):
                c = int(math.floor(u[k, s] * P))
                if c >= P:
                    c = 0
                turned = rel[c] if s == 0 else turned + rel[c]
                h = heading + turned
                ch, sh = math.cos(h), math.sin(h)
                for j in range(s * L, (s + 1) * L):
                    ax += ch
                    ay += sh
                    positions[k, j, 0] = x + ax
                    positions[k, j, 1] = y + ay
                    headings[k, j] = h
    else:
        lo, hi_x, hi_y = L - 0.5 + 1e-9, nx - 0.5 - L - 1e-9, ny - 0.5 - L - 1e-9
        ok = np.empty(P, dtype=np.bool_)
        for k in range(K):
            px, py, head = x, y, heading
            for s in range(S):
                if px < lo or px > hi_x or py < lo or py > hi_y:  # a primitive could leave the map
                    for p in range(P):
                        a = head + rel[p]
                        ok[p] = _inside(px + fL * math.cos(a), py + fL * math.sin(a), nx, ny)
                    c = draw(ok, u[k, s])
                else:  # all P admissible: the pick _draw would make
                    c = int(math.floor(u[k, s] * P))
                    if c >= P:
                        c = 0
                stay = False
                if c >= 0:
                    chosen = head + rel[c]
                else:  # facing out of a corner: turn back, or stay put where even that leaves the map
                    chosen = head + math.pi
                    stay = not _inside(px + fL * math.cos(chosen), py + fL * math.sin(chosen), nx, ny)
                ch, sh = math.cos(chosen), math.sin(chosen)
                for i in range(L):
                    j = s * L + i
                    if stay:
                        positions[k, j, 0] = px
                        positions[k, j, 1] = py
                    else:
                        positions[k, j, 0] = px + (i + 1.0) * ch
                        positions[k, j, 1] = py + (i + 1.0) * sh
                    headings[k, j] = chosen
                px, py, head = positions[k, s * L + L - 1, 0], positions[k, s * L + L - 1, 1], chosen
    cells = np.empty((K, n), dtype=np.int64)
    for k in range(K):
        for j in range(n):
            ix = min(max(int(np.rint(positions[k, j, 0])), 0), nx - 1)
            iy = min(max(int(np.rint(positions[k, j, 1])), 0), ny - 1)
            cells[k, j] = ix * ny + iy
    return positions, headings, cells, first_unvisited(cells, visited)


@njit(cache=True)
def first_unvisited(cells: np.ndarray, visited: np.ndarray) -> np.ndarray:
    """(K, L) True where cells[k, l] is unvisited and not met earlier on row k."""
    K, n = cells.shape
    counted = np.empty((K, n), dtype=np.bool_)
    seen_on_row = np.zeros(visited.size, dtype=np.int64)  # row number + 1 that last met the cell
    for k in range(K):
        for j in range(n):
            c = cells[k, j]
            counted[k, j] = not visited[c] and seen_on_row[c] != k + 1
            seen_on_row[c] = k + 1
    return counted
