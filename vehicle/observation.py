"""Observation models: image -> topic vector z, and the spatial prediction Z(x).

Theory of operation: the executive asks an observation model two things --
``observe(cell, image)``: the topic distribution z of the image just taken at
``cell``; and ``predict_map()``: the predicted topic distribution of every cell
of the map, flat (N, d), which the planner scores and the selectors reason
over; at an observed cell it is what was observed there, and the executive
reads the current z of every image from it (a learned model revises its
topics, so an image's z can change after the fact). ``version`` changes
whenever ``predict_map()`` would return something new, and
``changed_cells(since_version)`` names the flat cells that changed since then
(None: possibly all), so callers can keep what they derive from it.

:class:`OracleObservationModel` is the paper's assumption: z(I) is the true
topic distribution at the image's location and Z(x) is known everywhere.
:class:`LearnedObservationModel` sees for itself: each image goes through
:mod:`vehicle.perception` (descriptors -> online topic model -> z) and
:mod:`vehicle.spatial` predicts the cells not yet visited, optionally seeded by
a coarse prior map. :class:`SeenObservationModel` is the study's yardstick between
the two: the true z, but only at the cells the vehicle has visited, and the
learned model's spatial model (and planner) for the rest -- so the oracle's lead
over ``seen`` is what not knowing the unvisited map costs, and ``seen``'s over
``learned`` what imperfect perception costs. It reads the truth, so it is a
study mode only (``STUDY_OBSERVATION_MODES``); the vehicle process offers
``OBSERVATION_MODES``. All drop in without touching the planner or the selectors.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

import numpy as np

from corobot.vehicle.perception import ImageError, PerceptionConfig, make_perception
from corobot.vehicle.spatial import SpatialConfig, SpatialTopicModel


class ObservationModel(Protocol):
    n_topics: int
    shape: tuple[int, int]
    version: int

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        """(d,) topic distribution of ``image`` taken at ``cell``; may update the spatial model."""

    def predict_map(self) -> np.ndarray:
        """(nx * ny, d) predicted topic distribution of every cell (flat index ix * ny + iy)."""

    def changed_cells(self, since_version: int) -> np.ndarray | None:
        """Flat indices whose prediction changed since ``since_version``; None: possibly every cell."""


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

    def changed_cells(self, since_version: int) -> np.ndarray | None:
        return np.zeros(0, dtype=int)


class LearnedObservationModel:
    """Images in, topic distributions out, and a map of what the vehicle expects where.

    shape : (nx, ny) cells of the survey area.
    prior_classes : optional (nx, ny, C) coarse prior map on this grid (``learned+prior``).
    The perception's ``max_images`` most recent images are re-read whenever the topic
    centres are refined; older images keep the z they had (bounded time and memory).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        perception: PerceptionConfig = PerceptionConfig(),
        spatial: SpatialConfig = SpatialConfig(),
        prior_classes: np.ndarray | None = None,
    ) -> None:
        self.shape = (int(shape[0]), int(shape[1]))
        self.perception = make_perception(perception)
        self.n_topics = self.perception.n_topics
        compiled = perception.implementation == "compiled"  # the study's choice: numba for the spatial model too
        self.spatial = SpatialTopicModel(self.shape, self.n_topics, spatial, prior_classes, compiled=compiled)
        self.version = 0
        self._changed: np.ndarray | None = None
        self._recent_cells: deque[int] = deque(maxlen=perception.max_images)  # flat cell of each remembered image
        # the images the perception forgot, their z summed per cell (allocated at the first): a mission's
        # memory of them stays one row a cell however long it runs
        self._frozen_sum: np.ndarray | None = None
        self._frozen_count: np.ndarray | None = None
        self._has_prior = prior_classes is not None
        self._flat = self.spatial.update()

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        """z of ``image`` at ``cell``; raises :class:`vehicle.perception.ImageError` for a bad image."""
        if image is None:
            raise ImageError("the learned observation model needs the camera image")
        ix, iy = cell
        flat = ix * self.shape[1] + iy
        if self.perception.memory_full:
            self._freeze(self._recent_cells[0], self.perception.z_oldest())
        refined = self.perception.observe(image, cell=(ix, iy))  # raises before changing anything if the image is bad
        self._recent_cells.append(flat)
        if refined:
            self._reread()
            self._changed = None
            self._flat = self.spatial.update()
        else:
            touched = self.spatial.add(flat, self.perception.z_latest())
            # the cells whose prediction moved (a prior's class mapping moves everywhere)
            self._changed = None if self._has_prior else self.spatial.moved_
            self._flat = self.spatial.update(None if self._has_prior else touched, moved=self._changed)
        self.version += 1
        return self._flat[flat]

    def _freeze(self, flat: int, z: np.ndarray) -> None:
        """The oldest image is about to be forgotten: its z at its cell stays, as it is now."""
        if self._frozen_sum is None or self._frozen_count is None:
            self._frozen_sum = np.zeros((self.shape[0] * self.shape[1], self.n_topics))
            self._frozen_count = np.zeros(self.shape[0] * self.shape[1])
        self._frozen_sum[flat] += z
        self._frozen_count[flat] += 1

    def _reread(self) -> None:
        """Every remembered image's z under the refined topics: the spatial model is rebuilt."""
        self.spatial.reset()
        if self._frozen_count is not None and self._frozen_sum is not None:
            cells = np.flatnonzero(self._frozen_count)
            self.spatial.add_totals(cells, self._frozen_sum[cells], self._frozen_count[cells])
        self.spatial.add_many(np.fromiter(self._recent_cells, dtype=np.intp), self.perception.z_recent())
        self.spatial.rebuild()

    def predict_map(self) -> np.ndarray:
        return self._flat

    def uncertainty(self) -> np.ndarray:
        """(N,) 0 at observed cells, towards 1 far from any observation."""
        return self.spatial.uncertainty()

    def changed_cells(self, since_version: int) -> np.ndarray | None:
        if since_version == self.version:
            return np.zeros(0, dtype=int)
        return self._changed if since_version == self.version - 1 else None


class SeenObservationModel:
    """True z at the visited cells only; :mod:`vehicle.spatial` (as the learned model's) predicts the rest.

    ``topic_z`` is (nx, ny, d), the true topic map; a cell's true z enters the spatial model the first
    time the vehicle observes that cell and is never read anywhere else. The image is not needed.
    ``compiled``: the spatial model's kernel update in numba (the study's, as the learned mode's; the same
    bits).
    """

    def __init__(self, topic_z: np.ndarray, spatial: SpatialConfig = SpatialConfig(), compiled: bool = False) -> None:
        z = np.asarray(topic_z, dtype=float)
        self.shape = (int(z.shape[0]), int(z.shape[1]))
        self.n_topics = int(z.shape[2])
        self._truth = z.reshape(-1, self.n_topics)  # read at visited cells only
        self.spatial = SpatialTopicModel(self.shape, self.n_topics, spatial, compiled=compiled)
        self.version = 0
        self._changed: np.ndarray | None = None
        self._flat = self.spatial.update()

    def observe(self, cell: tuple[int, int], image: np.ndarray | None) -> np.ndarray:
        ix, iy = cell
        flat = ix * self.shape[1] + iy
        if not self.spatial.observed[flat]:  # a revisit changes nothing: the truth there is already known
            touched = self.spatial.add(flat, self._truth[flat])
            self._changed = self.spatial.moved_  # the cells whose prediction moved
            self._flat = self.spatial.update(touched, moved=self._changed)
            self.version += 1
        return self._flat[flat]

    def predict_map(self) -> np.ndarray:
        return self._flat

    def uncertainty(self) -> np.ndarray:
        """(N,) 0 at observed cells, towards 1 far from any observation."""
        return self.spatial.uncertainty()

    def changed_cells(self, since_version: int) -> np.ndarray | None:
        if since_version == self.version:
            return np.zeros(0, dtype=int)
        return self._changed if since_version == self.version - 1 else None


# ------------------------------------------------------------------ factory
OBSERVATION_MODES = ("oracle", "learned", "learned+prior")  # what the vehicle process can run
# what a study can run: also "seen", which reads the true topic map (a yardstick, not an onboard mode)
STUDY_OBSERVATION_MODES = ("oracle", "seen", "learned", "learned+prior")


def make_observation_model(
    mode: str,
    shape: tuple[int, int],
    *,
    topic_z: np.ndarray | None = None,
    prior_classes: np.ndarray | None = None,
    perception: PerceptionConfig = PerceptionConfig(),
    spatial: SpatialConfig = SpatialConfig(),
) -> ObservationModel:
    """The observation model for ``mode`` on a ``shape = (nx, ny)`` grid; ConfigError naming what is wrong.

    ``oracle`` and ``seen`` need ``topic_z`` (nx, ny, d), the true topic map (``seen`` reads it at
    visited cells only); ``learned`` sees for itself (no map);
    ``learned+prior`` also needs ``prior_classes`` (nx, ny, C), a coarse survey already on this grid
    (:func:`vehicle.prior.load_prior_map`).
    """
    from corobot.shared.errors import ConfigError

    shape = (int(shape[0]), int(shape[1]))
    if mode not in STUDY_OBSERVATION_MODES:
        raise ConfigError("observation", f"unknown mode {mode!r} (known: {', '.join(STUDY_OBSERVATION_MODES)})")
    if mode in ("oracle", "seen"):
        if topic_z is None:
            raise ConfigError("observation", f"the {mode} mode needs the true topic map (a world file)")
        if tuple(np.shape(topic_z)[:2]) != shape:
            raise ConfigError(
                "observation",
                f"topic map is {np.shape(topic_z)[0]}x{np.shape(topic_z)[1]} "
                f"cells, the survey area {shape[0]}x{shape[1]}",
            )
        if mode == "oracle":
            return OracleObservationModel(topic_z)
        # the study's compiled perception asks for its compiled spatial model in the seen mode too
        return SeenObservationModel(topic_z, spatial, compiled=perception.implementation == "compiled")
    if mode == "learned+prior" and prior_classes is None:
        raise ConfigError("prior_map", "learned+prior needs a prior map (--prior-map FILE)")
    return LearnedObservationModel(
        shape, perception, spatial, prior_classes=prior_classes if mode == "learned+prior" else None
    )
