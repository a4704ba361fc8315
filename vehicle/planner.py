"""Trajectory planner from motion primitives (the paper's planner, exactly).

Theory of operation: a *primitive* is a straight run of ``primitive_length``
one-cell steps at one of ``n_primitives`` angles spaced uniformly over
[-spread, +spread] relative to the current heading (13 angles over ±135°, so
22.5° apart, by default). A candidate trajectory is a sequence of
``sequence_length`` primitives drawn uniformly at random; each planning step
draws ``n_sequences`` of them. A trajectory's score is the sum of predicted
reward over the cells it passes that have not been visited yet, each cell
counted once. The robot follows the best one. With ``explore_sd`` > 0 and an
observation model that does not know the map, a cell's predicted reward is
taken at an upper confidence bound instead (:mod:`vehicle.exploration`); the
executive computes it and the regret selector uses the same.

Coordinates: positions are continuous (x, y) in cell units, x = north index,
y = east index; a position's cell is the nearest integer pair. Headings are
radians from north towards east (NED yaw), so a step is (cos h, sin h).

Map boundaries: a primitive is admissible only if its end point lies inside the
map (the map is convex, so then every cell on it does). Each primitive of a
sequence is drawn uniformly from the admissible ones; where none is admissible
(facing out of a corner) the robot turns back (a 180° primitive); where even
that leaves the map (a map narrower than a primitive) it stays put. So every
trajectory stays inside the map and the planner never fails.

Speed: a rollout plans 300 times, and a planning step is a few dozen numpy
operations on small arrays, so most of its time would be numpy's overhead per
call. :meth:`Planner.sample` therefore runs the same arithmetic in a compiled
loop (:mod:`vehicle.planner_kernel`, numba), one sequence and one primitive at
a time, testing admissibility only for a primitive that starts within one
primitive's length of an edge (elsewhere all 13 are admissible, and the
uniform picks the one the general rule would). The plain numpy statement of
the planner stays as ``implementation="reference"``: the oracle the tests
compare against bit for bit, and the benchmark's "before".

Invariants: all returned cells are inside the map; ``positions`` has shape
(n_sequences, sequence_length * primitive_length, 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _kernel():
    """vehicle.planner_kernel, imported on the first plan: numba costs a second of CPU at import, which
    `corobot vehicle --help` and the other CLI modules must not pay."""
    from corobot.vehicle import planner_kernel

    return planner_kernel


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannerConfig:
    n_primitives: int = 13
    primitive_length: int = 5
    spread_deg: float = 135.0
    n_sequences: int = 50
    sequence_length: int = 5
    implementation: str = "fast"  # or "reference": the plain, slower code, same output bit for bit
    # Exploration (learned modes): score each unvisited cell by its reward at the logit's mean plus this
    # many standard deviations of the spatial belief (vehicle.exploration). 0: the paper's greedy score;
    # an observation model with a known map (the oracle) is scored greedily whatever this is.
    explore_sd: float = 0.0

    def validate(self) -> None:
        from corobot.shared.config import positive

        for name in ("n_primitives", "primitive_length", "n_sequences", "sequence_length"):
            positive(f"planner.{name}", getattr(self, name))
        if self.implementation not in ("fast", "reference"):
            from corobot.shared.errors import ConfigError

            raise ConfigError("planner.implementation", f"must be 'fast' or 'reference', got {self.implementation!r}")
        if not (self.explore_sd >= 0.0 and np.isfinite(self.explore_sd)):
            from corobot.shared.errors import ConfigError

            raise ConfigError("planner.explore_sd", f"must be a finite number >= 0, got {self.explore_sd}")
        if not 0.0 <= self.spread_deg <= 180.0:
            from corobot.shared.errors import ConfigError

            raise ConfigError("planner.spread_deg", f"must be in [0, 180], got {self.spread_deg}")


@dataclass(frozen=True, slots=True, eq=False)
class TrajectorySet:
    """Candidate trajectories of one planning step.

    positions : (K, L, 2) float, continuous (x, y) after each one-cell step.
    headings  : (K, L) float, heading (rad) of each step.
    cells     : (K, L) int, flat cell index ``ix * ny + iy`` after each step.
    counted   : (K, L) bool, True where the cell is unvisited and met for the first time on that trajectory.
    """

    positions: np.ndarray
    headings: np.ndarray
    cells: np.ndarray
    counted: np.ndarray

    def scores(self, reward_flat: np.ndarray) -> np.ndarray:
        """(K,) sum of ``reward_flat`` (N,) over each trajectory's counted cells."""
        return np.where(self.counted, reward_flat[self.cells], 0.0).sum(1)

    def incidence(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct counted cells U (u,) and the (K, u) 0/1 matrix M with scores = M @ reward[U]."""
        k_idx, l_idx = np.nonzero(self.counted)
        cells = self.cells[k_idx, l_idx]
        unique, inverse = np.unique(cells, return_inverse=True)
        M = np.zeros((self.cells.shape[0], unique.size))
        M[k_idx, inverse] = 1.0
        return unique, M


class Planner:
    """Samples candidate trajectories from motion primitives; see the module docstring."""

    def __init__(self, config: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        c = config
        self.relative_angles_ = np.deg2rad(np.linspace(-c.spread_deg, c.spread_deg, c.n_primitives))

    def sample(
        self,
        position: tuple[float, float],
        heading_rad: float,
        shape: tuple[int, int],
        visited_flat: np.ndarray,
        rng: np.random.Generator,
    ) -> TrajectorySet:
        """Draw ``n_sequences`` trajectories starting at ``position`` with ``heading_rad``.

        visited_flat : (nx * ny,) bool, cells already visited (they score nothing).
        """
        if self.config.implementation == "reference":
            return self.sample_reference(position, heading_rad, shape, visited_flat, rng)
        c = self.config
        nx, ny = shape
        u = rng.random((c.n_sequences, c.sequence_length))  # one uniform per primitive choice, drawn up front
        positions, headings, cells, counted = _kernel().sample(
            float(position[0]),
            float(position[1]),
            float(heading_rad),
            int(nx),
            int(ny),
            self.relative_angles_,
            int(c.primitive_length),
            u,
            np.ascontiguousarray(visited_flat, dtype=bool),
        )
        return TrajectorySet(positions=positions, headings=headings, cells=cells, counted=counted)

    # ---------------------------------------------------------- reference
    def sample_reference(
        self,
        position: tuple[float, float],
        heading_rad: float,
        shape: tuple[int, int],
        visited_flat: np.ndarray,
        rng: np.random.Generator,
    ) -> TrajectorySet:
        """:meth:`sample` as first written (before the speed-up): the oracle of the tests."""
        c = self.config
        nx, ny = shape
        K, L, S = c.n_sequences, c.primitive_length, c.sequence_length
        u = rng.random((K, S))  # one uniform per primitive choice, drawn up front either way
        x, y = position
        reach = L * S + 0.5
        if reach <= x < nx - 0.5 - reach and reach <= y < ny - 0.5 - reach:
            # Far from every edge no primitive can leave the map: all are admissible.
            choice = np.floor(u * c.n_primitives).astype(int)
            seg_heading = heading_rad + np.cumsum(self.relative_angles_[choice], axis=1)  # (K, S)
            headings = np.repeat(seg_heading, L, axis=1)
            steps = np.stack([np.cos(headings), np.sin(headings)], -1)
            positions = np.asarray(position, dtype=float) + np.cumsum(steps, axis=1)
        else:
            positions, headings = self._sample_near_edges(position, heading_rad, nx, ny, u)
        ix = np.clip(np.rint(positions[..., 0]).astype(int), 0, nx - 1)
        iy = np.clip(np.rint(positions[..., 1]).astype(int), 0, ny - 1)
        cells = ix * ny + iy
        return TrajectorySet(
            positions=positions, headings=headings, cells=cells, counted=_first_unvisited_reference(cells, visited_flat)
        )

    def _sample_near_edges(self, position, heading_rad, nx, ny, u):
        """Primitive by primitive, each drawn among the admissible ones (module docstring)."""
        c = self.config
        K, L = c.n_sequences, c.primitive_length
        pos = np.tile(np.asarray(position, dtype=float), (K, 1))
        head = np.full(K, float(heading_rad))
        steps = np.arange(1, L + 1, dtype=float)
        all_pos, all_head = [], []
        for s in range(c.sequence_length):
            angles = head[:, None] + self.relative_angles_[None, :]  # (K, P)
            end = pos[:, None, :] + L * np.stack([np.cos(angles), np.sin(angles)], -1)
            choice = self._draw(self._inside(end, nx, ny), u[:, s])
            chosen = angles[np.arange(K), np.maximum(choice, 0)]
            stuck = np.flatnonzero(choice < 0)
            chosen[stuck] = head[stuck] + np.pi  # facing out of a corner: turn back
            end_back = pos[stuck] + L * np.stack([np.cos(chosen[stuck]), np.sin(chosen[stuck])], -1)
            stay = stuck[~self._inside(end_back, nx, ny)]
            direction = np.stack([np.cos(chosen), np.sin(chosen)], -1)  # (K, 2)
            seg = pos[:, None, :] + steps[None, :, None] * direction[:, None, :]
            seg[stay] = pos[stay, None, :]  # nowhere to go: stay put
            all_pos.append(seg)
            all_head.append(np.repeat(chosen[:, None], L, 1))
            pos, head = seg[:, -1, :], chosen
        return np.concatenate(all_pos, 1), np.concatenate(all_head, 1)

    @staticmethod
    def _inside(points: np.ndarray, nx: int, ny: int) -> np.ndarray:
        x, y = points[..., 0], points[..., 1]
        return (x >= -0.5) & (x < nx - 0.5) & (y >= -0.5) & (y < ny - 0.5)

    @staticmethod
    def _draw(ok: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Index of the True picked by uniforms ``u`` (K,) per row of ``ok`` (K, P); -1 where none."""
        counts = ok.sum(1)
        target = np.floor(u * counts).astype(int)  # which admissible one, 0-based
        rank = np.cumsum(ok, 1) - 1
        hit = ok & (rank == target[:, None])
        return np.where(counts > 0, hit.argmax(1), -1)


def _first_unvisited(cells: np.ndarray, visited_flat: np.ndarray) -> np.ndarray:
    """(K, L) True where cells[k, l] is unvisited and not met earlier on row k (compiled)."""
    return _kernel().first_unvisited(
        np.ascontiguousarray(cells, dtype=np.int64), np.ascontiguousarray(visited_flat, dtype=bool)
    )


def _first_unvisited_reference(cells: np.ndarray, visited_flat: np.ndarray) -> np.ndarray:
    """(K, L) True where cells[k, l] is unvisited and not met earlier on row k."""
    K, L = cells.shape
    order = np.argsort(cells, axis=1, kind="stable")  # stable: earlier steps first among equals
    sorted_cells = np.take_along_axis(cells, order, 1)
    first_sorted = np.ones((K, L), dtype=bool)
    first_sorted[:, 1:] = sorted_cells[:, 1:] != sorted_cells[:, :-1]
    first = np.zeros((K, L), dtype=bool)
    np.put_along_axis(first, order, first_sorted, 1)
    return first & ~visited_flat[cells]
