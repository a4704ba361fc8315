"""A judge that labels images from their pixels alone, as a person at the console must.

Theory of operation
-------------------
A person labelling seabed images knows what each kind of seabed looks like
(they have seen good photographs of each) and which kinds they find
interesting; they do not know the world's truth map. :class:`TextureJudge`
is that person, scripted:

* **what it has seen**: full-resolution example images of each texture (topic),
  an *examples file* (``.npz``: ``images`` (n, h, w, 3) uint8, ``topics`` (n,)
  int, ``profile`` (d,) float; written by ``sim.world.examples`` for a
  rehearsal, or from earlier dives' photographs in the field);
* **how it looks**: every image, example or received thumbnail, is scaled to
  :data:`WORK_PX` square (a thumbnail smaller than that is scaled *up*, so
  what the link lost is lost to the judge too) and cut into a 4 x 4 grid of
  patches; each patch is described by its mean colour, colour spread and
  the energy of its luminance gradients at two scales (texture);
* **what it decides**: a multinomial logistic regression, fitted on the
  examples' patches, names each patch's texture; the shares over the 16
  patches estimate the image's topic mix ``z``, and the image is interesting
  when ``profile . z >= 0.5`` (the profile ``p_k`` is the person's taste: the
  probability they find pure texture ``k`` interesting).

So its mistakes come from the image: a thumbnail too small or too coarse to
tell sand from gravel is misjudged as a person would misjudge it, and a
refinement that restores the texture can set it right.

Invariants: deterministic (the fit is a deterministic solver on fixed
data); ``judge`` never raises on a decoded image of any size >= 1 px.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from corobot.shared.errors import ConfigError

WORK_PX = 64
GRID = 4

__all__ = ["TextureJudge", "load_examples", "patch_features", "WORK_PX"]


def _work(rgb: np.ndarray) -> np.ndarray:
    """(WORK_PX, WORK_PX, 3) float32 0..1: the image scaled to the judging size (bicubic)."""
    img = Image.fromarray(np.asarray(rgb, dtype=np.uint8), "RGB")
    if img.size != (WORK_PX, WORK_PX):
        img = img.resize(
            (WORK_PX, WORK_PX), Image.Resampling.BICUBIC if min(img.size) < WORK_PX else Image.Resampling.LANCZOS
        )
    return np.asarray(img, dtype=np.float32) / 255.0


def patch_features(rgb: np.ndarray) -> np.ndarray:
    """(GRID * GRID, 10) features of one image: per patch mean RGB, RGB std, mean |gradient| at 1 and 2 px,
    and the luminance's std."""
    x = _work(rgb)
    lum = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    g1 = np.abs(np.diff(lum, axis=0, append=lum[-1:])) + np.abs(np.diff(lum, axis=1, append=lum[:, -1:]))
    l2 = lum[::2, ::2]
    g2 = np.abs(np.diff(l2, axis=0, append=l2[-1:])) + np.abs(np.diff(l2, axis=1, append=l2[:, -1:]))
    g2 = np.kron(g2, np.ones((2, 2), dtype=np.float32))[:WORK_PX, :WORK_PX]
    s = WORK_PX // GRID
    feats = []
    for i in range(GRID):
        for j in range(GRID):
            sl = (slice(i * s, (i + 1) * s), slice(j * s, (j + 1) * s))
            p = x[sl].reshape(-1, 3)
            feats.append(np.concatenate([p.mean(0), p.std(0), [g1[sl].mean(), g2[sl].mean(), lum[sl].std()]]))
    return np.asarray(feats, dtype=np.float64)


def load_examples(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(images (n, h, w, 3) uint8, topics (n,) int, profile (d,) float) from an examples ``.npz``.

    ConfigError (field ``examples``) when the file is missing or not such a file.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError("examples", f"examples file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as data:
            images, topics, profile = data["images"], data["topics"], data["profile"]
    except Exception as exc:  # noqa: BLE001 - zip/key/format errors all mean "not an examples file"
        raise ConfigError(
            "examples", f"{p} is not an examples .npz (images, topics, profile): {type(exc).__name__}: {exc}"
        ) from None
    if images.ndim != 4 or images.shape[3] != 3 or images.dtype != np.uint8 or len(images) != len(topics):
        raise ConfigError(
            "examples",
            f"{p}: images must be (n, h, w, 3) uint8 with one topic each, "
            f"got {images.shape} {images.dtype} and {len(topics)} topics",
        )
    profile = np.asarray(profile, dtype=np.float64)
    topics = np.asarray(topics, dtype=np.int64)
    if (
        profile.ndim != 1
        or not np.all((profile >= 0) & (profile <= 1))
        or topics.min() < 0
        or topics.max() >= len(profile)
    ):
        raise ConfigError("examples", f"{p}: profile must be (d,) probabilities and topics in 0..d-1")
    return images, topics, profile


class TextureJudge:
    """Fitted on example images of each texture; :meth:`judge` labels any image (see the module docstring)."""

    def __init__(self, images: np.ndarray, topics: np.ndarray, profile: np.ndarray) -> None:
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler

        self.profile_ = np.asarray(profile, dtype=np.float64)
        X = np.concatenate([patch_features(im) for im in images])
        y = np.repeat(np.asarray(topics), GRID * GRID)
        self.model_ = make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=2000))
        self.model_.fit(X, y)
        self.classes_ = self.model_.classes_

    @classmethod
    def from_file(cls, path: str | Path) -> "TextureJudge":
        return cls(*load_examples(path))

    def topic_shares(self, rgb: np.ndarray) -> np.ndarray:
        """(d,) estimated topic mix of the image (shares of its patches)."""
        pred = self.model_.predict(patch_features(rgb))
        z = np.zeros(len(self.profile_))
        np.add.at(z, pred, 1.0)
        return z / z.sum()

    def score(self, rgb: np.ndarray) -> float:
        """profile . z: the estimated probability the person finds this image interesting."""
        return float(self.profile_ @ self.topic_shares(rgb))

    def judge(self, rgb: np.ndarray) -> bool:
        return self.score(rgb) >= 0.5
