"""The study's operators: who answers a label request in an in-process mission.

Theory of operation
-------------------
``oracle`` (the paper's, the default) answers the true interest map R(x) at
the image's cell: a perfect operator. ``image`` (:class:`ImageJudgeOperator`)
answers as a person at the console must, from the picture alone:

* the vehicle's camera image of the cell at the rehearsal camera's resolution
  (``tile_px``, default the simulator's ``camera_px``; the study's own
  32 px camera stays what perception sees), from the unit's camera seed and
  config, so the same textures, water and lamps;
* cut to the thumbnail the vehicle would send within the study's byte budget
  (:func:`vehicle.thumbnail.fit_best_thumbnail`, what ``vehicle/node.py``
  sends) and decoded as the station decodes it;
* judged by :class:`topside.judge.TextureJudge`, the rehearsal's image
  operator, fitted on example photographs of each texture rendered by the same
  camera (:func:`sim.world.examples.texture_examples`, as ``corobot rehearse
  --operator image`` writes them) with the world's interest profile as its
  taste. It never reads R(x) or the topic map.

So label noise comes from what the link let through, not from a coin.

Why ``sim.study`` imports ``topside``: the judge is the operator station's
(the ``--operator image`` backend of ``corobot topside``), and a study must
label exactly as a rehearsal does, so the study drives it in-process as it
drives the vehicle's executive and the link model -- ``sim`` is the harness
around every side. The judge stays in ``topside/``: ``shared/`` holds contracts
with no heavy dependencies (the judge needs scikit-learn and Pillow, and the
vehicle never judges), and in ``sim/`` the station (a field process) would
have to import the simulator. ``vehicle`` and ``topside`` still never import
each other; only this module joins their pieces, as the real link does.

Invariants: an operator's answer depends on the cell alone (the thumbnail of
a cell is cached and a pure function of it), so rollouts that share a prefix
(:func:`sim.study.rollout.run_missions`) still agree step for step; deep
copies share the operator (``MissionRun.copy_mid_step``).
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["STUDY_OPERATORS", "ImageJudgeOperator", "make_image_operator", "camera_px_default"]

#: Operators of a study (``MissionConfig.operator``, ``StudyConfig.operator``, ``--operator``).
STUDY_OPERATORS = ("oracle", "image")


def camera_px_default() -> int:
    """The simulator's camera resolution (``SimServerConfig.camera_px``): what a rehearsal's vehicle sends from."""
    from corobot.sim.autopilot.server import CAMERA_PX

    return CAMERA_PX


class ImageJudgeOperator:
    """Labels a cell from the vehicle's thumbnail of it, through the station's image judge.

    ``camera``: renders the vehicle's full image of a cell (``render(ix, iy)``); ``judge``: has
    ``judge(rgb) -> bool`` (a :class:`topside.judge.TextureJudge`); ``thumbnail_bytes``: the budget.
    """

    name = "image-judge"

    def __init__(self, judge, camera, *, thumbnail_bytes: int) -> None:
        self.judge = judge
        self.camera = camera
        self.thumbnail_bytes = int(thumbnail_bytes)
        self._thumbs: dict[tuple[int, int], bytes] = {}
        self._verdicts: dict[bytes, bool] = {}
        self.undecodable = 0  # pictures that did not decode: answered "not interesting", as the station does

    def thumbnail(self, cell: tuple[int, int]) -> bytes:
        """The bytes the vehicle sends for the image of ``cell`` (cached: a function of the cell)."""
        key = (int(cell[0]), int(cell[1]))
        data = self._thumbs.get(key)
        if data is None:
            from corobot.vehicle.thumbnail import fit_best_thumbnail

            data = fit_best_thumbnail(self.camera.render(*key), max_bytes=self.thumbnail_bytes).data
            self._thumbs[key] = data
        return data

    def judge_bytes(self, data: bytes) -> bool:
        """The judge's verdict on a received thumbnail (never raises: undecodable is "not interesting")."""
        verdict = self._verdicts.get(data)
        if verdict is None:
            from corobot.shared.imagelayers import decode_image

            try:
                verdict = bool(self.judge.judge(decode_image(data)))
            except ValueError:
                self.undecodable += 1
                verdict = False
            self._verdicts[data] = verdict
        return verdict

    def label(self, cell: tuple[int, int]) -> bool:
        """Is the image of ``cell`` interesting, judged from the thumbnail the vehicle would send?"""
        return self.judge_bytes(self.thumbnail(cell))


@functools.lru_cache(maxsize=8)
def _fitted_judge(n_topics: int, camera_seed: int, camera_config, tile_px: int, profile: tuple[float, ...]):
    """A TextureJudge on the examples of these textures (cached: a unit's rollouts share one fit)."""
    from corobot.sim.world.examples import texture_examples
    from corobot.topside.judge import TextureJudge

    images, topics = texture_examples(
        n_topics, camera_seed=camera_seed, camera_config=camera_config, tile_px=tile_px, seed=camera_seed
    )
    return TextureJudge(images, topics, np.asarray(profile, dtype=np.float64))


def make_image_operator(
    topic_z: np.ndarray,
    profile,
    *,
    camera_seed: int,
    camera_config=None,
    tile_px: int | None = None,
    thumbnail_bytes: int = 300,
) -> ImageJudgeOperator:
    """The ``image`` operator of one unit: its camera (``camera_seed``, ``camera_config``, ``tile_px``; default
    the simulator's camera_px) behind a tile cache, and a judge fitted on that camera's texture examples with
    ``profile`` ((d,) interest probabilities per pure topic) as its taste."""
    from corobot.sim.study.tile_cache import TileCache
    from corobot.sim.world.camera import Camera
    from corobot.sim.world.maps import TopicMap

    px = camera_px_default() if tile_px is None else int(tile_px)
    topic_z = np.asarray(topic_z)
    judge = _fitted_judge(
        topic_z.shape[-1], int(camera_seed), camera_config, px, tuple(float(p) for p in np.asarray(profile).reshape(-1))
    )
    camera = TileCache(Camera(TopicMap(topic_z), seed=int(camera_seed), tile_px=px, config=camera_config))
    return ImageJudgeOperator(judge, camera, thumbnail_bytes=thumbnail_bytes)
