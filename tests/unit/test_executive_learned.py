"""The executive over a model whose beliefs move: current z, refits, incremental reward maps.

A scripted observation model stands in for the learned one (its prediction is
set by the test), so each behaviour is checked against scikit-learn or a full
recomputation rather than against the executive's own numbers.
"""

import numpy as np
import pytest
from sklearn.linear_model import LogisticRegression

from corobot.vehicle.executive import Executive, ExecutiveConfig, ImageObservation, LabelEvent, StepInput
from corobot.vehicle.observation import LearnedObservationModel
from corobot.vehicle.perception import PerceptionConfig
from corobot.vehicle.spatial import SpatialConfig

N, D = 12, 3


class ScriptedModel:
    """predict_map() is whatever the test sets; every change bumps the version (changed cells unknown)."""

    def __init__(self, z: np.ndarray) -> None:
        self.shape, self.n_topics = (N, N), D
        self.z = z.reshape(N * N, D).copy()
        self.version = 0

    def observe(self, cell, image):
        return self.z[cell[0] * N + cell[1]]

    def predict_map(self):
        return self.z

    def changed_cells(self, since_version):
        return None if since_version != self.version else np.zeros(0, dtype=int)

    def revise(self, z: np.ndarray) -> None:
        self.z = z.reshape(N * N, D).copy()
        self.version += 1


def step(exe, t, cell, labels=(), image=None):
    return exe.step(
        StepInput(
            now_s=float(t),
            position=tuple(map(float, cell)),
            heading_rad=0.0,
            observation=ImageObservation(image_id=t, stamp_s=float(t), cell=cell, image=image),
            labels=tuple(labels),
        )
    )


def test_a_revised_belief_about_labelled_images_refits_the_reward_model():
    rng = np.random.default_rng(0)
    model = ScriptedModel(rng.dirichlet(np.ones(D), size=(N, N)))
    exe = Executive(ExecutiveConfig(selector="uniform"), model)
    cells = [(1, 1), (2, 5), (7, 3), (9, 9), (4, 10)]
    answers = [True, False, True, False, True]
    for t, cell in enumerate(cells):
        step(exe, t, cell)
    step(exe, 5, (5, 5), labels=[LabelEvent(image_id=t, interesting=a) for t, a in enumerate(answers)])
    model.revise(rng.dirichlet(np.ones(D), size=(N, N)))  # the topics were refined: every z moved
    step(exe, 6, (5, 6))
    z_now = np.array([model.z[ix * N + iy] for ix, iy in cells])
    expected = LogisticRegression(C=1.0).fit(z_now, answers)
    np.testing.assert_allclose(exe.model.predict_proba(z_now), expected.predict_proba(z_now)[:, 1], atol=1e-5)
    np.testing.assert_allclose(exe.reward_map, expected.predict_proba(model.z)[:, 1], atol=1e-5)


def test_queries_carry_the_current_z_of_their_image():
    """The model revises its belief while observing (a refinement): the query says the new z."""
    model = ScriptedModel(np.full((N, N, D), 1 / D))
    exe = Executive(ExecutiveConfig(selector="uniform"), model)
    revised = np.full((N, N, D), 1 / D)
    revised[3, 3] = [0.7, 0.2, 0.1]
    observe = model.observe
    model.observe = lambda cell, image: (observe(cell, image), model.revise(revised))[0]  # z seen, then refined
    out = step(exe, 0, (3, 3))
    assert exe.images[0][0].tolist() == [1 / D] * D  # what it first saw
    np.testing.assert_allclose(out.query.z, [0.7, 0.2, 0.1])


def textures(seed):
    """Two colours of speckle, by cell parity of the row (a learnable world)."""
    rng = np.random.default_rng(seed)

    def tile(ix):
        colour = np.array([200, 170, 90]) if ix % 4 < 2 else np.array([40, 90, 120])
        return np.clip(colour * (0.5 + 0.5 * rng.random((32, 32, 1))), 0, 255).astype(np.uint8)

    return tile


@pytest.mark.parametrize("predictor", ["kernel", "nearest"])
def test_incremental_prediction_and_reward_map_equal_a_full_recomputation(predictor):
    model = LearnedObservationModel(
        (N, N),
        PerceptionConfig(n_topics=3, refine_every=7),
        SpatialConfig(bandwidth_cells=1.0, predictor=predictor, reach_cells=2.0),
    )  # a new image touches 7x7 cells (and, nearest, the cells it is now nearest to)
    exe = Executive(ExecutiveConfig(selector="entropy"), model)
    tile = textures(1)
    path = [(ix, iy) for ix in range(2, 10) for iy in (2, 6, 9)]
    partial = 0
    for t, (ix, iy) in enumerate(path):
        labels = [LabelEvent(image_id=t - 1, interesting=(path[t - 1][0] % 4 < 2))] if t % 3 == 1 else []
        step(exe, t, (ix, iy), labels=labels, image=tile(ix))
        incremental, uncertainty = model.predict_map().copy(), model.uncertainty().copy()
        np.testing.assert_allclose(incremental, model.spatial.update(None), atol=1e-12)  # every cell recomputed
        np.testing.assert_allclose(uncertainty, model.uncertainty(), atol=1e-12)  # the evidence too
        full = exe.model.predict_proba(model.predict_map())
        np.testing.assert_allclose(exe.reward_map, full, atol=1e-12)
        partial += model._changed is not None and len(model._changed) < N * N
    assert partial > len(path) / 2  # most steps took the incremental path
