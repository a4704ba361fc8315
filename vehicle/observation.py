"""Observation models: image -> topic vector z, and the spatial prediction Z(x).

Theory of operation: the executive asks an observation model two things --
``observe(cell, image)``: the topic distribution z of the image just taken at
``cell``; and ``predict_map()``: the predicted topic distribution of every cell
of the map, flat (N, d), which the planner scores and the selectors reason
over. ``version`` changes whenever ``predict_map()`` would return something
new, so callers can cache what they derive from it.

:class:`OracleObservationModel` is the paper's assumption: z(I) is the true
topic distribution at the image's location and Z(x) is known everywhere. A
learned backend (image features -> topic model, plus a spatial model for the
unvisited cells) implements the same three members and drops in without
touching the planner or the selectors.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class ObservationModel(Protocol):
    n_topics: int
    shape: tuple[int, int]
    version: int

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        """(d,) topic distribution of ``image`` taken at ``cell``; may update the spatial model."""

    def predict_map(self) -> np.ndarray:
        """(nx * ny, d) predicted topic distribution of every cell (flat index ix * ny + iy)."""


class OracleObservationModel:
    """The paper's oracle: true z at the location, Z(x) known. ``topic_z`` is (nx, ny, d)."""

    def __init__(self, topic_z: np.ndarray) -> None:
        self._z = np.asarray(topic_z, dtype=float)
        self.shape = self._z.shape[:2]
        self.n_topics = self._z.shape[2]
        self._flat = self._z.reshape(-1, self.n_topics)
        self.version = 0  # the prediction never changes

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        ix, iy = cell
        return self._z[ix, iy]

    def predict_map(self) -> np.ndarray:
        return self._flat
