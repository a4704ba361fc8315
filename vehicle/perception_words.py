"""Perception as a topic model over visual words (``PerceptionConfig(model="words")``), ROST's family.

Theory of operation
-------------------
*Words.* Each image's patches are described as in :mod:`vehicle.perception` (flat-field corrected,
``describe_batch`` with unit scales) and every patch emits one word of each of three types, each type
quantised by its own codebook in its own natural metric -- so no weight between feature groups is chosen:

* colour: the patch's mean CIE L*a*b* (a perceptually uniform space: Euclidean distance is colour
  difference);
* contrast: the spread of L* and the mean gradient magnitude (both in L* units);
* texture: the square root of the uniform-LBP histogram (Euclidean on square roots is the Hellinger
  distance between histograms).

A codebook is an online k-means of ``vocab_size`` centres (:class:`vehicle.perception.PatchTopicModel`:
k-means++ on the first image, MacQueen steps, Lloyd refinement every ``refine_every`` images over a seeded
sample of remembered patches); after a refinement every remembered image is quantised again. A token keeps
its topic responsibilities when its word id changes, so refining the vocabulary never resets the topics.

*Topics.* Topic k has one word distribution per word type, phi_k(w) = (N_wk + beta) / (N_k,type + V beta).
Image i's topic mixture has the prior a_ik = alpha_topic (active topics) + lambda * mean over its spatial
neighbours j of n_jk -- the images within ``neighbour_cells`` cells (Chebyshev) of its cell: ROST's
neighbourhood, so an ambiguous image is pulled to what surrounds it. Inference is collapsed variational
Bayes (CVB0, Asuncion et al. 2009): each token holds responsibilities gamma_t over topics, updated in
parallel over one image's tokens,

    gamma_tk  ~  (N_wk - gamma_tk + beta) / (N_k,type - gamma_tk + V_type beta) * (n_ik - gamma_tk + a_ik),

a few sweeps for the new image and ``refresh_iter`` for ``redescribe_per_step`` remembered ones per step
(round robin, the same images whose descriptors are refreshed under the current flat field) and the new
image's neighbours (their prior moved). CVB0 is deterministic: no random stream enters the topics.

*New topics.* Topics grow with what is seen, up to ``n_topics`` (the cap, and z's length): while a slot is
free, inference offers one empty topic beside the active ones, with prior weight ``new_topic`` (the
HDP/CRP concentration) and word likelihood 1 / V_type (an empty topic's). If an image puts at least
``birth_tokens`` tokens' worth of mass on it, the topic is born; otherwise that mass goes back to the
active topics. A topic whose total mass falls below half a token is freed.

*z.* The image's posterior mean mixture, z_k = (n_ik + lambda * nbr_ik + alpha) / sum, over all
``n_topics`` slots (a free slot holds alpha only): it sums to 1 and is > 0.

Invariants: the state is a deterministic function of the image sequence and their cells (the codebooks'
seeding and sampling are seeded), so replaying the same images after a restart rebuilds the same model;
per image the work is bounded (one image's tokens times the topics, a bounded number of remembered images
refreshed, the codebooks refined over at most ``refine_patches`` patches, every ``refine_every`` images
a re-quantisation of at most ``max_images`` images); memory holds ``max_images`` images and their tokens.
An image the memory forgets takes its tokens out of the topics.
"""

from __future__ import annotations

import dataclasses
import operator
from collections import deque

import numpy as np

from corobot.vehicle.perception import FlatField, PatchTopicModel, PerceptionConfig, canonical

# descriptor columns of describe_batch: L*, a*, b*, spread of L*, gradient, then the LBP histogram
_GROUPS = ((0, 3), (3, 5), (5, None))  # colour, contrast, texture
N_TYPES = len(_GROUPS)


def word_features(described: np.ndarray) -> list[np.ndarray]:
    """(..., n_patches, 15) raw descriptors -> per word type its (..., n_patches, F_type) features."""
    colour = described[..., 0:3]
    contrast = described[..., 3:5]
    texture = np.sqrt(np.maximum(described[..., 5:], 0.0))  # Hellinger: Euclidean on square roots
    return [colour, contrast, texture]


class WordTopicModel:
    """The topic model over words of every remembered image (CVB0 with a spatial prior and topic births).

    Pure core: ``add(key, cell, words, types)`` takes one image's tokens (``words`` global word ids,
    ``types`` their word type) and infers its topics; ``refresh(key)`` re-infers a remembered image;
    ``set_words(key, words)`` re-quantises one; ``remove(key)`` forgets one; ``z(key)`` is its mixture.
    ``vocab`` gives each type's vocabulary size (global ids are offset type by type).
    """

    def __init__(self, config: PerceptionConfig, vocab: tuple[int, ...]) -> None:
        self.config = config
        self.k = config.n_topics
        self.vocab = np.asarray(vocab, dtype=np.int64)
        self.offset = np.r_[0, np.cumsum(self.vocab)[:-1]]
        self.n_wk = np.zeros((int(self.vocab.sum()), self.k))  # word-topic mass
        self.n_tk = np.zeros((len(vocab), self.k))  # per word type, topic mass
        self.active = np.zeros(self.k, dtype=bool)
        self.n_births = 0
        self._words: dict[int, np.ndarray] = {}
        self._types: dict[int, np.ndarray] = {}
        self._gamma: dict[int, np.ndarray] = {}  # (T, K) responsibilities
        self._cell: dict[int, tuple[int, int]] = {}
        self._by_cell: dict[tuple[int, int], list[int]] = {}
        self._nbrs: dict[int, list[int]] = {}

    # -- neighbourhoods ---------------------------------------------------------------------
    def neighbours(self, key: int) -> list[int]:
        return self._nbrs[key]

    def _link(self, key: int, cell: tuple[int, int]) -> None:
        r = self.config.neighbour_cells
        found = []
        for dx in range(-r, r + 1):
            for dy in range(-r, r + 1):
                found.extend(self._by_cell.get((cell[0] + dx, cell[1] + dy), ()))
        cap = self.config.max_neighbours
        self._nbrs[key] = found[-cap:]
        for j in found:
            lst = self._nbrs[j]
            lst.append(key)
            if len(lst) > cap:
                del lst[0]  # the most recent neighbours are kept (bounded work and memory)
        self._by_cell.setdefault(cell, []).append(key)

    def _unlink(self, key: int) -> None:
        cell = self._cell[key]
        self._by_cell[cell].remove(key)
        if not self._by_cell[cell]:
            del self._by_cell[cell]
        for j in self._nbrs.pop(key):
            if key in self._nbrs.get(j, ()):
                self._nbrs[j].remove(key)

    def prior(self, key: int) -> np.ndarray:
        """(K,) the mixture prior of image ``key``: alpha_topic on active topics + lambda * neighbours' mean."""
        c = self.config
        a = np.where(self.active, c.topic_alpha, 0.0)
        nbrs = self._nbrs[key]
        if nbrs and c.neighbour_weight > 0:
            a = a + c.neighbour_weight * np.mean([self._gamma[j].sum(0) for j in nbrs], axis=0)
        return a

    # -- inference --------------------------------------------------------------------------
    def _infer(self, key: int, n_iter: int) -> None:
        c = self.config
        w, ty, g = self._words[key], self._types[key], self._gamma[key]
        free = np.flatnonzero(~self.active)
        offered = self.active.copy()
        newborn = -1
        if len(free):
            newborn = int(free[0])
            offered[newborn] = True
        a = self.prior(key)
        if newborn >= 0:
            a[newborn] += c.new_topic
        vbeta = (self.vocab * c.beta)[ty][:, None]  # (T, 1)
        n_i = g.sum(0)
        for _ in range(n_iter):
            nw = np.maximum(self.n_wk[w] - g, 0.0)
            nt = np.maximum(self.n_tk[ty] - g, 0.0)
            nd = np.maximum(n_i[None] - g, 0.0)
            p = (nw + c.beta) / (nt + vbeta) * (nd + a)
            p[:, ~offered] = 0.0
            p /= p.sum(1, keepdims=True)
            self._move(w, ty, p - g)
            g = p
            n_i = g.sum(0)
        if newborn >= 0:
            if n_i[newborn] >= c.birth_tokens:
                self.active[newborn] = True
                self.n_births += 1
            elif n_i[newborn] > 0:  # not born: its mass goes back to the active topics
                p = g.copy()
                p[:, newborn] = 0.0
                s = p.sum(1, keepdims=True)
                if self.active.any():
                    p = np.where(s > 0, p / np.where(s > 0, s, 1.0), self.active / self.active.sum())
                    self._move(w, ty, p - g)
                    g = p
        self._gamma[key] = g
        self._free_dead()

    def _move(self, w: np.ndarray, ty: np.ndarray, delta: np.ndarray) -> None:
        """Add ``delta`` (T, K) to the counts of the tokens' words ``w`` and types ``ty`` (a one-hot
        product: repeated words add up, as ``np.add.at`` would, at a tenth of its cost)."""
        cols = np.arange(len(w))
        hot = np.zeros((len(self.n_wk), len(w)))
        hot[w, cols] = 1.0
        self.n_wk += hot @ delta
        hot_t = np.zeros((len(self.n_tk), len(w)))
        hot_t[ty, cols] = 1.0
        self.n_tk += hot_t @ delta

    def recount(self) -> None:
        """Every count again from the tokens' words and responsibilities (after the vocabulary moved)."""
        keys = list(self._gamma)
        self.n_wk[:] = 0.0
        self.n_tk[:] = 0.0
        if not keys:
            return
        w = np.concatenate([self._words[k] for k in keys])
        ty = np.concatenate([self._types[k] for k in keys])
        g = np.concatenate([self._gamma[k] for k in keys])
        for k in range(self.k):
            self.n_wk[:, k] = np.bincount(w, weights=g[:, k], minlength=len(self.n_wk))
            self.n_tk[:, k] = np.bincount(ty, weights=g[:, k], minlength=len(self.n_tk))

    def _free_dead(self) -> None:
        dead = self.active & (self.n_tk.sum(0) < 0.5)
        if dead.any():
            for key, g in self._gamma.items():
                if g[:, dead].any():
                    p = g.copy()
                    p[:, dead] = 0.0
                    s = p.sum(1, keepdims=True)
                    alive = self.active & ~dead
                    p = np.where(s > 0, p / np.where(s > 0, s, 1.0), alive / max(alive.sum(), 1))
                    self._move(self._words[key], self._types[key], p - g)
                    self._gamma[key] = p
            self.active &= ~dead
            self.n_wk[:, dead] = 0.0
            self.n_tk[:, dead] = 0.0

    def add(self, key: int, cell: tuple[int, int], words: np.ndarray, types: np.ndarray) -> None:
        """One new image's tokens: linked to its neighbours, topics inferred (a topic may be born)."""
        self._words[key] = np.asarray(words, dtype=np.int64)
        self._types[key] = np.asarray(types, dtype=np.int64)
        self._gamma[key] = np.zeros((len(words), self.k))
        self._cell[key] = (int(cell[0]), int(cell[1]))
        self._link(key, self._cell[key])
        self._infer(key, self.config.cvb_iter)

    def refresh(self, key: int) -> None:
        self._infer(key, self.config.refresh_iter)

    def set_words(self, key: int, words: np.ndarray) -> None:
        """Image ``key``'s tokens now read as ``words`` (a re-description or a refined vocabulary)."""
        words = np.asarray(words, dtype=np.int64)
        g, ty = self._gamma[key], self._types[key]
        self._move(self._words[key], ty, -g)
        self._move(words, ty, g)
        self._words[key] = words

    def remove(self, key: int) -> None:
        """Forget image ``key``: its tokens leave the topics, it leaves its neighbourhoods."""
        self._move(self._words[key], self._types[key], -self._gamma[key])
        self._unlink(key)
        for d in (self._words, self._types, self._gamma, self._cell):
            del d[key]
        self._free_dead()

    def z(self, key: int) -> np.ndarray:
        """(K,) image ``key``'s posterior mean mixture: sums to 1, > 0."""
        c = self.config
        a = self.prior(key) - np.where(self.active, c.topic_alpha, 0.0)  # the neighbours' part
        v = self._gamma[key].sum(0) + a + c.alpha
        return v / v.sum()


class WordsPerception:
    """Image -> words -> topics, learned online: :class:`vehicle.perception.Perception`'s interface.

    ``observe(image, cell=...)`` takes one image (its grid cell feeds the spatial prior); ``z_recent()``
    is the current z of every remembered image, oldest first.
    """

    def __init__(self, config: PerceptionConfig = PerceptionConfig(model="words")) -> None:
        config.validate()
        self.config = config
        self.flat_field = FlatField(config.canonical_px, blur_px=config.canonical_px / 16)
        v = config.vocab_size
        self.codebooks = [
            PatchTopicModel(dataclasses.replace(config, n_topics=v, seed=config.seed + 101 * t, model="kmeans"))
            for t in range(N_TYPES)
        ]
        self.topics = WordTopicModel(config, (v,) * N_TYPES)
        n = config.n_patches
        self._types = np.repeat(np.arange(N_TYPES), n)
        self.n_images = 0
        self._images: deque[np.ndarray] = deque(maxlen=config.max_images)
        self._features: deque[np.ndarray] = deque(maxlen=config.max_images)  # raw descriptors (n, 15)
        self._keys: deque[int] = deque(maxlen=config.max_images)
        self._next_redescribe = 0
        self._rng = np.random.default_rng([config.seed, 13])

    @property
    def n_topics(self) -> int:
        return self.config.n_topics

    @property
    def memory_full(self) -> bool:
        return len(self._images) == self.config.max_images

    def _describe_many(self, stack: np.ndarray) -> np.ndarray:
        c = self.config
        if c.implementation == "compiled":
            from corobot.vehicle.perception_kernel import describe_batch
        else:
            from corobot.vehicle.perception_numpy import describe_batch
        flat = self.flat_field.estimate() if c.flat_field else None
        return describe_batch(stack, flat, c.patch_px, c.stride_px, np.ones(15))

    def _words(self, features: np.ndarray) -> np.ndarray:
        """(n_patches, 15) -> (3 n_patches,) global word ids, type by type."""
        ids = []
        for t, (book, f) in enumerate(zip(self.codebooks, word_features(features))):
            ids.append(book._nearest(f) + self.topics.offset[t])
        return np.concatenate(ids)

    def observe(self, image: np.ndarray, cell: tuple[int, int] | None = None) -> bool:
        """Learn from one image taken at grid ``cell`` (None: no neighbours); True when the vocabulary was
        refined (every remembered image's z may have moved)."""
        c = self.config
        rgb = canonical(image, operator.index(c.canonical_px)).astype(np.float32)
        if self.memory_full:
            self.topics.remove(self._keys[0])
        if c.flat_field:
            self.flat_field.update(rgb.astype(float))
        self._images.append(rgb)
        again = []
        for _ in range(min(c.redescribe_per_step, len(self._images) - 1)):
            i = self._next_redescribe % (len(self._images) - 1)
            again.append(i)
            self._next_redescribe = i + 1
        described = self._describe_many(np.stack([rgb, *(self._images[i] for i in again)]).astype(float))
        features = described[0]
        self._features.append(features)
        for i, f in zip(again, described[1:]):
            self._features[i] = f
        for book, f in zip(self.codebooks, word_features(features)):
            book.partial_fit(f)
        key = self.n_images
        self._keys.append(key)
        self.n_images += 1
        refined = self.n_images % c.refine_every == 0
        if refined:
            self._refine_vocabulary()
        else:
            for i in again:
                self.topics.set_words(self._keys[i], self._words(self._features[i]))
        # a cell of None (no position) gets a cell of its own no other image shares
        where = (-10**9 - key, 0) if cell is None else (int(cell[0]), int(cell[1]))
        self.topics.add(key, where, self._words(features), self._types)
        refresh = list(dict.fromkeys([*(self._keys[i] for i in again), *self.topics.neighbours(key)[-c.redescribe_per_step :]]))
        for k in refresh:
            self.topics.refresh(k)
        return refined

    def _refine_vocabulary(self) -> None:
        every = np.concatenate(list(self._features))
        if len(every) > self.config.refine_patches:
            every = every[self._rng.choice(len(every), self.config.refine_patches, replace=False)]
        for book, f in zip(self.codebooks, word_features(every)):
            book.refine(f)
        # every remembered image quantised again in one pass (the newest is added after this)
        keys = [k for k in self._keys if k in self.topics._words]
        if keys:
            ids = self._words(np.stack(list(self._features)[: len(keys)]).reshape(-1, 15))  # (3 m n,) type-major
            n = self.config.n_patches
            per_image = ids.reshape(N_TYPES, len(keys), n).transpose(1, 0, 2).reshape(len(keys), -1)
            for key, words in zip(keys, per_image):
                self.topics._words[key] = words
            self.topics.recount()

    def z_latest(self) -> np.ndarray:
        return self.topics.z(self._keys[-1])

    def z_oldest(self) -> np.ndarray:
        return self.topics.z(self._keys[0])

    def z_recent(self) -> np.ndarray:
        """(m, K) current z of the remembered images, oldest first."""
        return np.stack([self.topics.z(k) for k in self._keys])
