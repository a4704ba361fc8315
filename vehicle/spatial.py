"""Spatial observation model: what the vehicle expects to see at cells it has not visited.

Theory of operation
-------------------
A kernel-smoothed Dirichlet (in the spirit of Gaussian-Dirichlet observation
models, SanSoucie et al. 2020). At every cell x the belief about the topic
distribution is Dirichlet(a(x)) with

    a(x) = prior_strength * m(x) + sum_i k(x, x_i) * z_i,
    k(x, x_i) = exp(-|x - x_i|^2 / (2 h^2))          (h = bandwidth_cells),

the sum over the observations (x_i, z_i) -- one per observed cell, its mean z. Its mean a / sum(a) is the
prediction; the evidence ``n(x) = sum_i k(x, x_i)`` (observations' worth of
support, shown as the prediction's uncertainty 1 / (1 + n)) falls to 0 far
from any data, where the prediction is the prior mean m(x): uniform when the
vehicle knows nothing, or a coarse prior map (a low-resolution survey in its
own classes c) mapped into the vehicle's topics through what the vehicle has
seen: E[z | class c], estimated from the observed cells weighted by their
class share, shrunk towards uniform while few cells of a class are seen.

At an observed cell the prediction *is* the observation there (the mean of
the observations at that cell): the model reproduces what it has seen and
only predicts what it has not. The kernel sums are kept per cell: a new
observation adds its kernel to the cells within ``truncate`` bandwidths (a
few hundred cells, whatever the number of observations), and
:meth:`SpatialTopicModel.rebuild` recomputes them all at once as a separable
Gaussian filter of the grid when every z has moved; both give the same sums.

``predictor = "nearest"`` predicts an unobserved cell from the *nearest*
observed cell instead of a kernel average, shrunk towards the prior mean with
distance d:

    mean(x) = lam(d) * z_nearest + (1 - lam(d)) * m(x),   lam(d) = exp(-d^2 / (2 r^2))  (r = reach_cells).

A kernel average blends the topics on both sides of a boundary into a mixture
no cell has, and a reward model that has learned one topic is interesting
scores that mixture low; the nearest observation keeps the boundary sharp
(the seabed is patches: sand, then rock). Ties in distance go to the lowest
flat index, so the nearest cell does not depend on the order of observation
and :meth:`SpatialTopicModel.rebuild` gives what the adds gave. The kernel
sums are kept either way: the evidence (uncertainty, the exploring planner's
concentration) is the kernel's. A newly observed cell costs one pass over the
grid (which cells it is now nearest to); a re-read of the same cells, none.

Invariants: predictions are (N, K), rows on the simplex, > 0; with no
observation and no prior map every row is 1/K; the flat index is
``ix * ny + iy``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True, kw_only=True)
class SpatialConfig:
    bandwidth_cells: float = 4.0
    prior_strength: float = 0.5  # the prior mean's weight, in observations' worth
    class_shrinkage: float = 3.0  # cells' worth of uniform belief in each prior class's topic mapping
    truncate: float = 3.0  # the kernel is cut at this many bandwidths
    # "nearest" (the default): the nearest observed cell's z, shrunk to the prior over reach_cells; "kernel":
    # the kernel average over bandwidth_cells, the published studies' until the words + nearest ones
    predictor: str = "nearest"
    reach_cells: float = 8.0  # "nearest": the distance at which the nearest observation's weight is exp(-1/2)

    def validate(self) -> None:
        from corobot.shared.config import positive

        for name in ("bandwidth_cells", "prior_strength", "class_shrinkage", "truncate", "reach_cells"):
            positive(name, getattr(self, name))
        if self.predictor not in PREDICTORS:
            from corobot.shared.errors import ConfigError

            raise ConfigError("spatial.predictor", f"must be one of {', '.join(PREDICTORS)}, got {self.predictor!r}")


PREDICTORS = ("kernel", "nearest")


class SpatialTopicModel:
    """Predicts z at every cell of a (nx, ny) grid from observed cells (see the module docstring).

    prior_classes : optional (nx, ny, C) class shares of a coarse prior map, already on this
        grid (:func:`vehicle.prior.load_prior_map` resamples a survey file onto it).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        n_topics: int,
        config: SpatialConfig = SpatialConfig(),
        prior_classes: np.ndarray | None = None,
        compiled: bool = False,
    ) -> None:
        config.validate()
        self.shape = (int(shape[0]), int(shape[1]))
        self.n_topics = int(n_topics)
        self.config = config
        n = self.shape[0] * self.shape[1]
        self._sum = np.zeros((n, self.n_topics))  # sum of the observed z at each cell
        self._count = np.zeros(n)
        if prior_classes is not None:
            prior_classes = np.asarray(prior_classes, dtype=float)
            if prior_classes.shape[:2] != self.shape or prior_classes.ndim != 3:
                raise ValueError(f"prior classes must be {self.shape} x C, got {prior_classes.shape}")
            prior_classes = prior_classes.reshape(n, -1)
        self._prior = prior_classes
        # the discrete kernel, 1-D, peak 1 (k(x, x) = 1: an observation counts once at its own cell)
        h = config.bandwidth_cells
        self._radius = int(config.truncate * h + 0.5)
        offsets = np.arange(-self._radius, self._radius + 1)
        self._kernel = np.exp(-0.5 * (offsets / h) ** 2)
        self._smooth = np.zeros((n, self.n_topics + 1))  # kernel sums of z (K columns) and of 1 (evidence)
        # _bump in vehicle.spatial_kernel (numba: the study's speed) or in numpy (the vehicle's: no numba
        # loaded onboard, tests/unit/test_vehicle_footprint.py); the same bits
        self._compiled = bool(compiled)
        self.mean_ = np.full((n, self.n_topics), 1.0 / self.n_topics)
        self.evidence_ = np.zeros(n)
        self.moved_: np.ndarray | None = None  # the cells whose mean the last add can move (see add)
        self._nearest_cells = config.predictor == "nearest"
        if self._nearest_cells:  # per cell: squared distance to, and flat index of, its nearest observed cell
            gx, gy = np.divmod(np.arange(n), self.shape[1])
            self._grid = (gx.astype(float), gy.astype(float))
            self._near_d2 = np.full(n, np.inf)
            self._near = np.full(n, n, dtype=np.intp)  # n: none yet (above every real index, for the tie rule)

    @property
    def observed(self) -> np.ndarray:
        """(N,) bool: cells with at least one observation."""
        return self._count > 0

    def _cell_z(self, flat) -> np.ndarray:
        return self._sum[flat] / np.maximum(self._count[flat], 1)[..., None]

    def reset(self) -> None:
        """Forget every observation (before re-adding them all with :meth:`rebuild`)."""
        self._sum[:] = 0
        self._count[:] = 0
        self._smooth[:] = 0
        # the nearest cells are kept: they depend on which cells are observed, not on their z, and a
        # rebuild after the same cells are added again (a learned model re-reading its images) need not
        # redo them

    def add(self, flat_index: int, z: np.ndarray, *, smooth: bool = True) -> np.ndarray:
        """Record one observation; returns the flat cells whose kernel sums or nearest observation it
        changed (what :meth:`update` must recompute). ``moved_`` is then the cells whose prediction
        (``mean_``) it can move: the kernel predictor's window, or the nearest predictor's cells this one
        is nearest to (their mean is lam(d) * its z + ...; elsewhere only the evidence changes). Without a
        prior map; a prior's class mapping moves every cell.

        With ``smooth=False`` the kernel sums are left for :meth:`rebuild` (many adds at once).
        """
        ix, iy = divmod(int(flat_index), self.shape[1])
        revisit = self._count[flat_index] > 0
        if smooth and revisit:
            self._bump(ix, iy, -1.0)  # the cell's mean changes: take its old contribution out
        self._sum[flat_index] += z
        self._count[flat_index] += 1
        self.moved_ = None
        if not smooth:
            return np.zeros(0, dtype=int)
        window = self._bump(ix, iy, 1.0)
        if not self._nearest_cells:
            self.moved_ = window
            return window
        # the cells this one is now nearest to; on a revisit also those it already was (its mean moved)
        moved = self._near == flat_index if revisit else self._claim(int(flat_index))
        self.moved_ = np.flatnonzero(moved)
        moved[window] = True  # the union, sorted and unique as np.union1d's, without its sort
        return np.flatnonzero(moved)

    def _claim(self, flat_index: int) -> np.ndarray:
        """Make observed cell ``flat_index`` the nearest of every cell it is nearer to (ties: lower index);
        returns the (N,) mask of the cells it took."""
        ix, iy = divmod(flat_index, self.shape[1])
        d2 = (self._grid[0] - ix) ** 2 + (self._grid[1] - iy) ** 2  # integers, exact in float
        taken = (d2 < self._near_d2) | ((d2 == self._near_d2) & (flat_index < self._near))
        self._near_d2[taken] = d2[taken]
        self._near[taken] = flat_index
        return taken

    def add_many(self, flat_indices: np.ndarray, z: np.ndarray) -> None:
        """Record observations (m,) at ``flat_indices`` with z (m, K), as ``add(..., smooth=False)`` in order
        would (``np.add.at`` adds each cell's rows in the order given, so the sums are the same bits); the
        kernel sums are left for :meth:`rebuild`."""
        flat_indices = np.asarray(flat_indices, dtype=np.intp).reshape(-1)
        np.add.at(self._sum, flat_indices, np.asarray(z, dtype=float).reshape(len(flat_indices), -1))
        np.add.at(self._count, flat_indices, 1.0)

    def add_totals(self, flat_indices: np.ndarray, z_sums: np.ndarray, counts: np.ndarray) -> None:
        """Record observations already summed per cell: ``counts`` (m,) of them at ``flat_indices`` (m,),
        their z summed to ``z_sums`` (m, K). Onto an empty cell that is what :meth:`add_many` of the same
        observations in the same order would hold, to the bit (the sum started from 0 too); the kernel
        sums are left for :meth:`rebuild`."""
        flat_indices = np.asarray(flat_indices, dtype=np.intp).reshape(-1)
        self._sum[flat_indices] += np.asarray(z_sums, dtype=float).reshape(len(flat_indices), -1)
        self._count[flat_indices] += np.asarray(counts, dtype=float).reshape(-1)

    def _bump(self, ix: int, iy: int, sign: float) -> np.ndarray:
        """Add (sign +1) or remove (-1) the kernel of cell (ix, iy)'s mean z, exactly as :meth:`rebuild` would."""
        nx, ny = self.shape
        value = np.r_[self._cell_z(ix * ny + iy), 1.0]  # (K + 1,)
        if self._compiled:
            from corobot.vehicle.spatial_kernel import bump

            return bump(self._smooth.reshape(nx, ny, -1), self._kernel, self._radius, ix, iy, value, float(sign))
        r = self._radius
        x0, x1, y0, y1 = max(0, ix - r), min(nx, ix + r + 1), max(0, iy - r), min(ny, iy + r + 1)
        wx = self._kernel[x0 - ix + r : x1 - ix + r]
        wy = self._kernel[y0 - iy + r : y1 - iy + r]
        window = self._smooth.reshape(nx, ny, -1)[x0:x1, y0:y1]
        window += sign * (wx[:, None, None] * wy[None, :, None]) * value
        gx, gy = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1), indexing="ij")
        return (gx * ny + gy).reshape(-1)

    def rebuild(self) -> None:
        """Recompute the kernel sums from every observation (a Gaussian filter of the grid).

        Only the box of the observed cells grown by the kernel's radius is filtered: outside it every sum
        is 0, and inside it the zero padding ``mode="constant"`` adds is what the rest of the grid holds,
        so each output is the same sum of the same terms as filtering the whole grid.
        """
        from corobot.vehicle.numpy_ops import correlate1d  # scipy.ndimage's, to the bit

        nx, ny = self.shape
        seen = self.observed
        self._smooth[:] = 0.0
        cells = np.flatnonzero(seen)
        if self._nearest_cells:
            claimed = self._near == np.arange(len(self._count))  # a claimed cell is its own nearest (d = 0)
            if (claimed & ~seen).any():  # a cell is no longer observed: start again
                self._near_d2[:] = np.inf
                self._near[:] = len(self._count)
                claimed[:] = False
            for c in np.flatnonzero(seen & ~claimed):  # any order: ties go by index
                self._claim(int(c))
        if len(cells) == 0:
            return
        ix, iy = np.divmod(cells, ny)
        r = self._radius
        x0, x1 = max(0, int(ix.min()) - r), min(nx, int(ix.max()) + r + 1)
        y0, y1 = max(0, int(iy.min()) - r), min(ny, int(iy.max()) + r + 1)
        stack = np.zeros((x1 - x0, y1 - y0, self.n_topics + 1))
        stack[ix - x0, iy - y0, :-1] = self._cell_z(cells)
        stack[ix - x0, iy - y0, -1] = 1.0  # one observation's worth per observed cell: a revisit sharpens it only
        for axis in (0, 1):
            stack = correlate1d(stack, self._kernel, axis=axis, mode="constant")
        self._smooth.reshape(nx, ny, -1)[x0:x1, y0:y1] = stack

    def prior_mean(self, cells=slice(None)) -> np.ndarray:
        """(n, K) the prediction far from data at ``cells``: uniform, or the prior map through E[z | class]."""
        k = self.n_topics
        if self._prior is None:
            return np.full((len(self._count[cells]), k), 1.0 / k)
        seen = self.observed
        w = self._prior[seen]  # (n_seen, C) class shares of the observed cells
        s = self.config.class_shrinkage
        class_topics = (w.T @ self._cell_z(np.flatnonzero(seen)) + s / k) / (w.sum(0)[:, None] + s)  # (C, K)
        return self._prior[cells] @ class_topics

    def update(self, cells: np.ndarray | None = None, *, moved: np.ndarray | None = None) -> np.ndarray:
        """Recompute the prediction at ``cells`` (flat indices; None: every cell); returns ``mean_`` (N, K).

        ``moved``: of ``cells``, those whose mean can have changed (:meth:`add`'s ``moved_``); the others
        get their evidence only (the nearest predictor's mean there reads nothing that changed)."""
        at: slice | np.ndarray = slice(None) if cells is None else np.asarray(cells, dtype=int)
        k = self.n_topics
        if moved is not None and cells is not None and self._nearest_cells:
            self.evidence_[at] = np.maximum(self._smooth[at, k], 0.0)
            at = np.asarray(moved, dtype=int)
        smooth = np.maximum(self._smooth[at], 0.0)  # float round-off of the removals stays >= 0
        idx = np.arange(len(self._count))[at]
        if self._nearest_cells:
            lam = np.exp(-0.5 * self._near_d2[at] / self.config.reach_cells**2)[:, None]  # 0 with none observed
            near = np.minimum(self._near[at], len(self._count) - 1)  # "none" reads any cell, at weight 0
            mean = lam * self._cell_z(near) + (1.0 - lam) * self.prior_mean(at)
        else:
            alpha = self.config.prior_strength * self.prior_mean(at) + smooth[:, :k]
            mean = alpha / alpha.sum(1, keepdims=True)
        seen = self._count[at] > 0
        mean[seen] = self._cell_z(idx[seen])
        self.mean_[at] = mean
        self.evidence_[at] = smooth[:, k]
        return self.mean_

    def concentration(self, cells=slice(None)) -> np.ndarray:
        """(n,) total concentration A = prior_strength + evidence of the Dirichlet belief at ``cells``;
        inf at observed cells (their z is what was seen). The exploring planner's spread
        (:mod:`vehicle.exploration`). Valid for the cells :meth:`update` last recomputed."""
        a = self.config.prior_strength + self.evidence_[cells]
        return np.where(self._count[cells] > 0, np.inf, a)

    def uncertainty(self) -> np.ndarray:
        """(N,) in (0, 1]: 1 far from data, small near many observations, 0 at observed cells."""
        u = 1.0 / (1.0 + self.evidence_)
        u[self.observed] = 0.0
        return u
