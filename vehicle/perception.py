"""Perception onboard: camera image -> patch descriptors -> topic distribution z.

Theory of operation
-------------------
*Features.* An image is resized to a canonical ``canonical_px`` square (a
user's 1920x1080 downward photograph and the simulator's 32 px tile alike) and
cut into overlapping ``patch_px`` patches every ``stride_px``. Each patch is
described by its colour in CIE L*a*b* (a perceptual colour space: mean L*,
a*, b* and the spread of L*), its mean gradient magnitude, and a histogram of
uniform local binary patterns (Ojala et al. 2002; rotation-invariant texture).
Each feature group is divided by a fixed scale (never a learned one). Before
that, a flat-field estimate -- the running mean of the blurred images seen so
far -- divides out what every image shares: the vehicle lights' vignetting and
the water's colour cast (the "grey world" correction used for AUV imagery).
Remembered images are described again, a few per step, as the estimate
improves.

*Topics.* A topic is a cluster of patch descriptors; an image is a document
whose patches come from a mixture of topics (a Gaussian-emission topic model:
the image's topic proportions z, the topics' centres shared by every image).
The centres are learned online: every image's patches update them
(MacQueen's sequential k-means, seeded by k-means++ on the first image), and every
``refine_every`` images a few Lloyd iterations warm-started from the current
centres run over a bounded sample of the remembered patches, which undoes the
drift an online k-means accumulates. The z of an image is the Dirichlet-smoothed
sum of its patches' soft responsibilities,
``z_k = (alpha + sum_p r_pk) / (K alpha + n_patches)``.

Speed and memory: ``implementation="numpy"`` (the default, and the vehicle's) describes the step's
images in one batch of whole-array numpy operations and runs the Lloyd iterations the same way
(:mod:`vehicle.perception_numpy`); ``"compiled"`` does the same arithmetic in
:mod:`vehicle.perception_kernel` (numba), 2-3x faster, for the study's thousands of rollouts (numba and
LLVM cost about 90 MB of resident memory, too much for the vehicle's embedded computer); ``"reference"``
is the plain numpy/scikit-image code, the oracle. ``numpy`` sums each patch in another order than the
kernel (separably: rows, then columns), so the three agree to round-off (about 1e-15 relative; the
tests allow 1e-12) and, but for a near tie, give the same labels: over a whole mission a patch all but
equidistant from two centres can go either way, and the paths part (docs/perception.md). The resize to
the canonical square and the seeding use numpy stand-ins for scikit-image's ``resize`` and scikit-learn's
``kmeans_plusplus``, equal to them.

Invariants: descriptors are (n_patches, N_FEATURES) float; z sums to 1 and
is > 0; the model's state is a deterministic function of the sequence of
images (seeded), so replaying the same images after a restart rebuilds it
exactly; time per image and memory are bounded (``max_images`` remembered,
``refine_patches`` per refinement).
"""

from __future__ import annotations

import operator
from collections import deque
from dataclasses import dataclass

import numpy as np

from corobot.shared.errors import ConfigError

IMPLEMENTATIONS = ("numpy", "compiled", "reference")
MODELS = ("kmeans", "words")
N_LBP = 10  # uniform LBP with 8 neighbours: 9 uniform codes + 1 for the rest
N_FEATURES = 5 + N_LBP  # L*, a*, b*, spread of L*, gradient, LBP histogram
# Colour weighs most: chosen on the simulator's three cameras (3 maps each, offline k-means AMI:
# procedural 0.79, photo 0.80, underwater 0.69, against 0.76, 0.67, 0.50 with equal weights).
_SCALE = np.r_[2 / 25, 2 / 15, 2 / 15, 1 / 16, 1 / 16, np.full(N_LBP, 1.5)]
_GREY = np.array([0.299, 0.587, 0.114])
_NEAREST_BLOCK = 4096  # rows of a nearest-centre pass (see PatchTopicModel._nearest)


class ImageError(ValueError):
    """An image perception cannot use; the message says why."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PerceptionConfig:
    n_topics: int = 10
    canonical_px: int = 32  # every image is resized to this square first
    patch_px: int = 8
    stride_px: int = 4
    alpha: float = 0.1  # Dirichlet smoothing of z
    temperature: float = 0.5  # soft-assignment temperature, squared descriptor units
    refine_every: int = 10  # images between Lloyd refinements of the topic centres
    refine_iter: int = 5
    refine_patches: int = 8192  # patches drawn from the remembered images for each refinement
    # images remembered (re-described, re-read); older ones keep their z. A refinement's time and the memory
    # grow with it: at 2000 a long rehearsal's vehicle held 252 MB (issue 20: 200); docs/perception.md
    max_images: int = 1000
    redescribe_per_step: int = 4  # remembered images described again per step (round robin)
    count_cap: int = 2000  # patches' worth of memory of each topic centre between refinements
    flat_field: bool = True  # divide out the running mean illumination (vignetting, colour cast)
    seed: int = 0
    # "numpy" (no compiled code: the vehicle's), "compiled" (numba: the study's speed; equal to round-off,
    # on the maps tested the same bits) or "reference" (the plain numpy/scikit-image code, equal to round-off)
    implementation: str = "numpy"
    # "words" (the default): a topic model over visual words with a spatial prior and topics born as they are
    # seen (vehicle/perception_words.py; n_topics is then the cap); "kmeans": the Gaussian-emission topic
    # model of patch descriptors (this module), the published studies' until the words + nearest studies
    # (docs/results.md) showed words keeps more of the oracle's reward. The settings below are words' only.
    model: str = "words"
    vocab_size: int = 48  # words per word type (colour, contrast, texture), each its own online codebook
    topic_alpha: float = 0.5  # prior mass of each active topic in an image's mixture
    beta: float = 0.1  # symmetric prior of each topic's word distributions
    new_topic: float = 1.0  # prior mass of an unborn topic (the HDP/CRP concentration)
    birth_tokens: float = 30.0  # tokens' worth of an image's mass that make an offered topic born
    neighbour_cells: int = 1  # images within this many cells (Chebyshev) are an image's neighbours
    neighbour_weight: float = 1.0  # the neighbours' mean topic counts in an image's prior, times this
    max_neighbours: int = 16  # the most recent neighbours kept per image (bounded work)
    cvb_iter: int = 10  # CVB0 sweeps over a new image's tokens
    refresh_iter: int = 6  # CVB0 sweeps over a remembered image refreshed
    # vocabulary and topics start over at images refine_every * 1, 2, 4, ... up to this many (then only refine)
    rebuild_until: int = 40
    codebook_patches: int = 2048  # patches drawn for each codebook refinement (~40 a word; bounded time)
    # "word": every word its own token (a patch gives three); "patch": a patch is one token whose three
    # words share its topic (chosen on the procedural camera: "word" 0.79, "patch" 0.75 AMI, 3 maps)
    token: str = "word"

    def validate(self) -> None:
        from corobot.shared.config import positive

        for name in (
            "n_topics",
            "canonical_px",
            "patch_px",
            "stride_px",
            "alpha",
            "temperature",
            "refine_every",
            "refine_iter",
            "refine_patches",
            "count_cap",
            "max_images",
        ):
            positive(name, getattr(self, name))
        if self.n_topics < 2:
            raise ConfigError("n_topics", f"need at least 2 topics, got {self.n_topics}")
        if self.patch_px > self.canonical_px:
            raise ConfigError("patch_px", f"{self.patch_px} is larger than canonical_px {self.canonical_px}")
        if self.model not in MODELS:
            raise ConfigError("model", f"must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.model == "words":
            for name in (
                "vocab_size",
                "topic_alpha",
                "beta",
                "new_topic",
                "birth_tokens",
                "max_neighbours",
                "cvb_iter",
                "refresh_iter",
                "rebuild_until",
                "codebook_patches",
            ):
                positive(name, getattr(self, name))
            for name in ("neighbour_cells", "neighbour_weight"):
                if not getattr(self, name) >= 0:
                    raise ConfigError(name, f"must be >= 0, got {getattr(self, name)!r}")
            if self.token not in ("word", "patch"):
                raise ConfigError("token", f"must be 'word' or 'patch', got {self.token!r}")
            if self.vocab_size < 2:
                raise ConfigError("vocab_size", f"need at least 2 words, got {self.vocab_size}")
            if self.vocab_size > self.n_patches:
                raise ConfigError(
                    "vocab_size", f"{self.vocab_size} is more than the {self.n_patches} patches of an image"
                )
        if self.implementation not in IMPLEMENTATIONS:
            raise ConfigError(
                "implementation", f"must be one of {', '.join(IMPLEMENTATIONS)}, got {self.implementation!r}"
            )

    @property
    def n_patches(self) -> int:
        side = (self.canonical_px - self.patch_px) // self.stride_px + 1
        return side * side


def check_image(image: object) -> np.ndarray:
    """The image as (H, W, 3) uint8, or :class:`ImageError` naming what is wrong."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImageError(f"image must be uint8 RGB, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ImageError(f"image must be (height, width, 3) RGB, got shape {image.shape}")
    if min(image.shape[:2]) < 8:
        raise ImageError(f"image of {image.shape[0]}x{image.shape[1]} px is too small (8 px at least)")
    return image


def canonical(image: np.ndarray, px: int) -> np.ndarray:
    """(px, px, 3) float RGB in [0, 1]: the image resized (area-averaged) to the canonical square."""
    rgb = check_image(image).astype(float) / 255.0
    if rgb.shape[:2] == (px, px):
        return rgb
    from corobot.vehicle.perception_numpy import resize  # scikit-image's resize(order=1, anti_aliasing), to round-off

    return resize(rgb, px)


def _windows(a: np.ndarray, patch: int, stride: int) -> np.ndarray:
    """(S, S, ...) -> (n_patches, ...) window means."""
    from numpy.lib.stride_tricks import sliding_window_view

    w = sliding_window_view(a, (patch, patch), axis=(0, 1))[::stride, ::stride]
    return w.mean(axis=(-2, -1)).reshape(-1, *a.shape[2:])


def patch_features(rgb: np.ndarray, config: PerceptionConfig) -> np.ndarray:
    """(n_patches, N_FEATURES) descriptors of a canonical (S, S, 3) float RGB image in [0, 1]."""
    from skimage.color import rgb2lab
    from skimage.feature import local_binary_pattern

    rgb = np.clip(rgb, 0.0, 1.0)
    lab = rgb2lab(rgb)
    grey = np.rint(rgb @ _GREY * 255).astype(np.uint8)
    lbp = local_binary_pattern(grey, 8, 1, "uniform").astype(int)
    one_hot = np.eye(N_LBP)[np.minimum(lbp, N_LBP - 1)]
    gy, gx = np.gradient(lab[..., 0])
    p, s = config.patch_px, config.stride_px
    colour = _windows(lab, p, s)  # (n, 3)
    spread = np.sqrt(np.maximum(_windows(lab[..., 0] ** 2, p, s) - colour[:, 0] ** 2, 0.0))
    gradient = _windows(np.hypot(gx, gy), p, s)
    texture = _windows(one_hot, p, s)  # (n, N_LBP) fractions
    return np.column_stack([colour, spread, gradient, texture]) * _SCALE


class FlatField:
    """Running mean of the blurred images: the illumination every image shares.

    ``correct(rgb)`` divides it out per pixel and channel and rescales to mid grey, so a
    bright centre and dark corners (vehicle lights) or a blue-green cast (water) do not
    read as texture or topic. The first images only see their own blur (local contrast).
    """

    def __init__(self, px: int, blur_px: float) -> None:
        self.sum = np.zeros((px, px, 3))
        self.n = 0
        self.blur_px = blur_px

    def update(self, rgb: np.ndarray) -> None:
        from corobot.vehicle.numpy_ops import gaussian_filter  # scipy.ndimage's, to the bit

        self.sum += gaussian_filter(rgb, sigma=(self.blur_px, self.blur_px, 0), mode="reflect")
        self.n += 1

    def estimate(self) -> np.ndarray | None:
        """(px, px, 3) the running mean of the blurred images, None before the first."""
        return None if self.n == 0 else self.sum / self.n

    def correct(self, rgb: np.ndarray) -> np.ndarray:
        if self.n == 0:
            return rgb
        flat = self.sum / self.n
        return np.clip(rgb / np.maximum(flat, 1e-3) * 0.5, 0.0, 1.0)


class PatchTopicModel:
    """The online topic model over patch descriptors (see the module docstring).

    ``partial_fit(features)`` learns from one image's (n_patches, F) descriptors;
    ``refine(sample)`` runs Lloyd iterations over a (n, F) sample of past patches;
    ``transform(features)`` gives z for a stack (m, n_patches, F) -> (m, K).
    ``centres_`` is None until the first image.
    """

    def __init__(self, config: PerceptionConfig) -> None:
        config.validate()
        self.config = config
        self.centres_: np.ndarray | None = None
        self._counts = np.zeros(config.n_topics)

    def partial_fit(self, features: np.ndarray) -> None:
        """Learn from one image: seed the centres by k-means++ on the first, then MacQueen steps."""
        c = self.config
        if self.centres_ is None:
            if len(features) >= c.n_topics:
                from corobot.vehicle.numpy_ops import kmeans_plusplus  # scikit-learn's, without its 65 MB

                self.centres_, _ = kmeans_plusplus(features, c.n_topics, seed=c.seed)
                self._counts = np.ones(c.n_topics)
        else:
            self._online_step(features)

    def _online_step(self, features: np.ndarray) -> None:
        """MacQueen's sequential k-means: each patch pulls its nearest centre by 1 / count.

        The count is capped so that the centres keep following what the vehicle sees.
        (scikit-learn's MiniBatchKMeans.partial_fit does the same in 4 ms a call, 50x this.)
        """
        assert self.centres_ is not None, "partial_fit steps only once k-means++ seeded the centres"
        if self.config.implementation == "compiled":
            from corobot.vehicle.perception_kernel import macqueen_step

            self.centres_ = np.ascontiguousarray(self.centres_, dtype=float)  # updated in place
            self._counts = np.ascontiguousarray(self._counts, dtype=float)
            features = np.ascontiguousarray(features, dtype=float)
            macqueen_step(features, self.centres_, self._counts, float(self.config.count_cap))
            return
        nearest = self._nearest(features)
        for k in np.unique(nearest):
            rows = features[nearest == k]
            self._counts[k] = min(float(self._counts[k]) + len(rows), self.config.count_cap)
            self.centres_[k] += (rows.mean(0) - self.centres_[k]) * len(rows) / self._counts[k]

    def _nearest(self, features: np.ndarray, centres: np.ndarray | None = None) -> np.ndarray:
        """(n,) each row's nearest centre: d2 = |f|^2 - 2 f.c + |c|^2, the first minimum.

        In blocks of ``_NEAREST_BLOCK`` rows: a re-quantisation of every remembered patch (98 000 rows
        at 2000 images) then works in cache, 4x faster than one pass over (n, K) temporaries. Each row's
        d2 is the same arithmetic either way; the block is a multiple of every BLAS kernel's row unroll,
        so the product's rows take the kernels they would take in one call."""
        centres = self.centres_ if centres is None else centres
        assert centres is not None, "only called once the centres are seeded"
        if self.config.implementation == "compiled":  # one call, no temporaries (a words step makes a dozen)
            from corobot.vehicle.perception_kernel import nearest

            return nearest(np.ascontiguousarray(features, dtype=float), np.ascontiguousarray(centres, dtype=float))
        c2, ct = (centres**2).sum(1)[None], centres.T
        if len(features) <= _NEAREST_BLOCK:  # one image's patches: one block, without the loop's overhead
            return ((features**2).sum(1)[:, None] - 2 * features @ ct + c2).argmin(1)
        out = np.empty(len(features), dtype=np.intp)
        for lo in range(0, len(features), _NEAREST_BLOCK):
            f = features[lo : lo + _NEAREST_BLOCK]
            out[lo : lo + len(f)] = ((f**2).sum(1)[:, None] - 2 * f @ ct + c2).argmin(1)
        return out

    def refine(self, sample: np.ndarray) -> None:
        """Lloyd iterations over ``sample`` from the current centres; a centre left with almost
        no patches is re-seeded at the patch worst explained by the others (a split of the widest topic).

        (Plain numpy: scikit-learn's KMeans spends 10x longer on validation and threads at this size.)
        """
        if self.centres_ is None:
            return
        centres = self.centres_.copy()
        k = len(centres)
        if self.config.implementation == "compiled":
            from corobot.vehicle.perception_kernel import lloyd

            centres, labels = lloyd(np.ascontiguousarray(sample, dtype=float), centres, self.config.refine_iter)
        elif self.config.implementation == "numpy":
            from corobot.vehicle.perception_numpy import lloyd as numpy_lloyd

            centres, labels = numpy_lloyd(sample, centres, self.config.refine_iter)
        else:
            for _ in range(self.config.refine_iter):
                labels = self._nearest(sample, centres)
                one_hot = labels[:, None] == np.arange(k)[None]
                sizes = one_hot.sum(0)
                sums = one_hot.T.astype(float) @ sample
                filled = sizes > 0
                centres[filled] = sums[filled] / sizes[filled, None]
            labels = self._nearest(sample, centres)
        sizes = np.bincount(labels, minlength=k)
        d2 = ((sample - centres[labels]) ** 2).sum(1)
        for j in np.flatnonzero(sizes < 0.01 * len(sample)):
            worst = int(d2.argmax())
            centres[j] = sample[worst]
            d2[worst] = 0.0
        self.centres_ = centres
        self._counts = np.maximum(sizes.astype(float), 1.0)

    def transform(self, features: np.ndarray) -> np.ndarray:
        """(m, n_patches, F) descriptors -> (m, K) topic distributions (uniform before any image)."""
        c = self.config
        features = np.asarray(features, dtype=float)
        m, n = features.shape[:2]
        if self.centres_ is None:
            return np.full((m, c.n_topics), 1.0 / c.n_topics)
        flat = features.reshape(-1, features.shape[-1])
        if c.implementation == "compiled":
            from corobot.vehicle.perception_kernel import soft_counts

            counts = soft_counts(np.ascontiguousarray(flat), self.centres_, float(c.temperature), n)
            return (c.alpha + counts) / (c.n_topics * c.alpha + n)
        d2 = (flat**2).sum(1)[:, None] - 2 * flat @ self.centres_.T + (self.centres_**2).sum(1)[None]
        logits = -(d2 - d2.min(1, keepdims=True)) / c.temperature
        r = np.exp(logits)
        r /= r.sum(1, keepdims=True)
        counts = r.reshape(m, n, -1).sum(1)
        return (c.alpha + counts) / (c.n_topics * c.alpha + n)


def describe_stack(stack: np.ndarray, config: PerceptionConfig, flat_field: FlatField, scale) -> np.ndarray:
    """(m, S, S, 3) canonical RGB -> (m, n_patches, N_FEATURES) descriptors times ``scale``, under the flat
    field's present estimate, by the config's batch code: numba's kernel ("compiled") or whole-array numpy."""
    if config.implementation == "compiled":
        from corobot.vehicle.perception_kernel import describe_batch
    else:
        from corobot.vehicle.perception_numpy import describe_batch
    flat = flat_field.estimate() if config.flat_field else None
    return describe_batch(stack, flat, config.patch_px, config.stride_px, scale)


class Perception:
    """Image -> descriptors -> z, learned online: the vehicle's eyes.

    ``observe(image)`` takes one image into the model and its memory; ``z_recent()``
    gives the current z of every remembered image (oldest first). The memory keeps the
    ``max_images`` most recent images; each step ``redescribe_per_step`` of them are
    described again under the current flat field (round robin), so the early images,
    seen before the illumination was known, do not stay described as they first were.
    """

    def __init__(self, config: PerceptionConfig = PerceptionConfig()) -> None:
        config.validate()
        if config.implementation == "reference":
            import skimage.color  # noqa: F401  -- imported now, not in the first mission step (0.6 s)
            import skimage.feature  # noqa: F401

        self.config = config
        self.flat_field = FlatField(config.canonical_px, blur_px=config.canonical_px / 16)
        self.topics = PatchTopicModel(config)
        self.n_images = 0
        self._images: deque[np.ndarray] = deque(maxlen=config.max_images)  # canonical RGB, float32
        self._features: deque[np.ndarray] = deque(maxlen=config.max_images)
        self._next_redescribe = 0
        self._rng = np.random.default_rng([config.seed, 11])

    @property
    def n_topics(self) -> int:
        return self.config.n_topics

    @property
    def memory_full(self) -> bool:
        """True when the next image pushes the oldest one out of the memory."""
        return len(self._images) == self.config.max_images

    def _describe(self, rgb: np.ndarray) -> np.ndarray:
        if self.config.implementation != "reference":
            return self._describe_many(rgb[None])[0]
        if self.config.flat_field:
            rgb = self.flat_field.correct(rgb)
        return patch_features(rgb, self.config)

    def _describe_many(self, stack: np.ndarray) -> np.ndarray:
        """(m, S, S, 3) canonical RGB -> (m, n_patches, N_FEATURES), all under the present flat field."""
        c = self.config
        if c.implementation == "reference":
            return np.stack([self._describe(rgb) for rgb in stack])
        return describe_stack(stack, c, self.flat_field, _SCALE)

    def observe(self, image: np.ndarray, cell: tuple[int, int] | None = None) -> bool:
        """Learn from one image (ImageError if it is unusable); True when the topics were refined.

        ``cell`` (where it was taken) is not used: this model has no spatial prior (the words model has)."""
        c = self.config
        rgb = canonical(image, operator.index(c.canonical_px)).astype(np.float32)  # as remembered
        if c.flat_field:
            self.flat_field.update(rgb.astype(float))
        self._images.append(rgb)
        again = []
        for _ in range(min(c.redescribe_per_step, len(self._images) - 1)):
            i = self._next_redescribe % (len(self._images) - 1)  # the newest is described anyway
            again.append(i)
            self._next_redescribe = i + 1
        # the newest and the remembered ones in one batch: the flat field does not move between them, and
        # an image's descriptors depend on nothing else (so each is what describing it alone gives)
        described = self._describe_many(np.stack([rgb, *(self._images[i] for i in again)]).astype(float))
        features = described[0]
        self._features.append(features)
        for i, f in zip(again, described[1:]):
            self._features[i] = f
        self.topics.partial_fit(features)
        self.n_images += 1
        if self.n_images % c.refine_every == 0:
            self.topics.refine(self._sample())
            return True
        return False

    def _sample(self) -> np.ndarray:
        """Up to ``refine_patches`` patches drawn uniformly from the remembered images."""
        every = np.concatenate(list(self._features))
        if len(every) <= self.config.refine_patches:
            return every
        return every[self._rng.choice(len(every), self.config.refine_patches, replace=False)]

    def z_latest(self) -> np.ndarray:
        return self.topics.transform(self._features[-1][None])[0]

    def z_oldest(self) -> np.ndarray:
        return self.topics.transform(self._features[0][None])[0]

    def z_recent(self) -> np.ndarray:
        """(m, K) current z of the remembered images, oldest first."""
        return self.topics.transform(np.stack(list(self._features)))

    def transform(self, features: np.ndarray) -> np.ndarray:
        return self.topics.transform(features)


def make_perception(config: PerceptionConfig = PerceptionConfig()):
    """The perception ``config.model`` names: :class:`Perception` or
    :class:`vehicle.perception_words.WordsPerception`."""
    config.validate()
    if config.model == "words":
        from corobot.vehicle.perception_words import WordsPerception

        return WordsPerception(config)
    return Perception(config)
