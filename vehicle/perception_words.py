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
k-means++ on the first image, MacQueen steps; every ``refine_every`` images one codebook, in turn, gets
Lloyd iterations over a seeded sample of ``codebook_patches`` remembered patches, and that type's words of
every remembered image are quantised again). A token keeps its topic responsibilities when its word id
changes, so refining the vocabulary never resets the topics. At ``refine_every`` x 1, 2, 4, ... images up
to ``rebuild_until`` the vocabulary is learned afresh and the topics re-inferred image by image in the
order seen: the first codebook, seeded on one image, describes that image's texture finely and the rest
coarsely, and topics fitted on it would keep that bias.

*Tokens.* With ``token="word"`` (the default) each word is a token of its own; with ``token="patch"`` a
patch is one token whose three words all come from its topic (the likelihood is their product).

*Topics.* Topic k has one word distribution per word type, phi_k(w) = (N_wk + beta) / (N_k,type + V beta).
Image i's topic mixture has the prior a_ik = alpha_topic (active topics) + lambda * mean over its spatial
neighbours j of n_jk -- the images within ``neighbour_cells`` cells (Chebyshev) of its cell: ROST's
neighbourhood, so an ambiguous image is pulled to what surrounds it. Inference is collapsed variational
Bayes (CVB0, Asuncion et al. 2009): each token holds responsibilities gamma_t over topics, updated in
parallel over one image's tokens,

    gamma_tk  ~  (N_wk - gamma_tk + beta) / (N_k,type - gamma_tk + V_type beta) * (n_ik - gamma_tk + a_ik),

``cvb_iter`` sweeps for the new image and ``refresh_iter`` for ``redescribe_per_step`` remembered ones per
step (round robin, the same images whose descriptors are refreshed under the current flat field) and as
many of the new image's neighbours (their prior moved), except on a refinement step. CVB0 is deterministic:
no random stream enters the topics.

*New topics.* Topics grow with what is seen, up to ``n_topics`` (the cap, and z's length): while a slot is
free, inference offers one empty topic beside the active ones, with prior weight ``new_topic`` (the
HDP/CRP concentration) and word likelihood 1 / V_type (an empty topic's). If an image puts at least
``birth_tokens`` tokens' worth of mass on it, the topic is born; otherwise that mass goes back to the
active topics (the first image always founds a topic). A topic whose mass falls below half a token is
freed.

*z.* The image's posterior mean mixture, z_k = (n_ik + lambda * nbr_ik + alpha) / sum, over all
``n_topics`` slots (a free slot holds alpha only): it sums to 1 and is > 0.

Invariants: the state is a deterministic function of the image sequence and their cells (the codebooks'
seeding and sampling are seeded), so replaying the same images after a restart rebuilds the same model;
per image the work is bounded (one image's tokens times the topics, a bounded number of remembered images
refreshed, the codebooks refined over at most ``codebook_patches`` patches, every ``refine_every`` images
a re-quantisation of at most ``max_images`` images); memory holds ``max_images`` images and their tokens.
An image the memory forgets takes its tokens out of the topics.
"""

from __future__ import annotations

import dataclasses
import operator
from collections import deque

import numpy as np

from corobot.vehicle.perception import FlatField, PatchTopicModel, PerceptionConfig, canonical, describe_stack

# descriptor columns of describe_batch: L*, a*, b*, spread of L*, gradient, then the LBP histogram
_GROUPS = ((0, 3), (3, 5), (5, None))  # colour, contrast, texture
N_TYPES = len(_GROUPS)


def word_features(described: np.ndarray) -> list[np.ndarray]:
    """(..., n_patches, 15) raw descriptors -> per word type its (..., n_patches, F_type) features."""
    return [type_features(described, m) for m in range(N_TYPES)]


def type_features(described: np.ndarray, word_type: int) -> np.ndarray:
    """(..., n_patches, 15) raw descriptors -> word type ``word_type``'s (..., n_patches, F_type) features."""
    lo, hi = _GROUPS[word_type]
    if hi is None:  # texture, the LBP histogram to the end: Hellinger, Euclidean on square roots
        return np.sqrt(np.maximum(described[..., lo:], 0.0))
    return described[..., lo:hi]  # colour, contrast


def _rows_of(mask: np.ndarray) -> slice | np.ndarray:
    """The rows ``mask`` selects: a slice when they are one run (a view, not a copy), else their indices."""
    rows = np.flatnonzero(mask)
    if len(rows) and rows[-1] - rows[0] + 1 == len(rows):
        return slice(int(rows[0]), int(rows[-1]) + 1)
    return rows if len(rows) else slice(0, 0)


def _scatter(rows: np.ndarray, values: np.ndarray, n_rows: int) -> np.ndarray:
    """(n_rows, K): ``values`` (T, K) summed into ``rows`` (T,) -- ``np.add.at`` as one weighted bincount."""
    k = values.shape[1]
    flat = (rows[:, None] * k + np.arange(k)[None]).ravel()
    return np.bincount(flat, weights=values.ravel(), minlength=n_rows * k).reshape(n_rows, k)


class WordTopicModel:
    """The topic model over the tokens of every remembered image (CVB0, spatial prior, topic births).

    A token is a patch: one word of each type (``words`` (T, n_types) global ids, column m of type m),
    all drawn from the token's one topic. Pure core: ``add(key, cell, words)`` takes one image's tokens and
    infers its topics; ``refresh(key)`` re-infers a remembered image; ``set_words(key, words)``
    re-quantises one; ``remove(key)`` forgets one; ``z(key)`` is its mixture. ``vocab`` gives each type's
    vocabulary size (global ids are offset type by type).
    """

    def __init__(self, config: PerceptionConfig, vocab: tuple[int, ...]) -> None:
        self.config = config
        self.k = config.n_topics
        self.vocab = np.asarray(vocab, dtype=np.int64)
        self.offset = np.r_[0, np.cumsum(self.vocab)[:-1]]
        self.n_wk = np.zeros((int(self.vocab.sum()), self.k))  # word-topic mass
        self.n_tk = np.zeros((len(vocab), self.k))  # per word type, the mass of the tokens with a word of it
        self.active = np.zeros(self.k, dtype=bool)
        self._compiled = False  # the study's kernels (vehicle/perception_words_kernel.py) for one-word tokens
        if config.implementation == "compiled":
            from corobot.vehicle.perception_words_kernel import MAX_TOPICS

            self._compiled = self.k <= MAX_TOPICS  # beyond, numpy's pairwise sum recurses: the numpy path
        self.n_births = 0
        self._words: dict[int, np.ndarray] = {}
        # per image, its one-word tokens' (word ids, types, V_type * beta), or None (tokens of several words)
        self._single: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        # per image and word type, its tokens with a word of that type: a slice where they are one run (as in
        # both layouts WordsPerception makes), else their row indices -- for a re-quantisation's gathers;
        # found when one first needs them (most images are re-described several times in between)
        self._rows: dict[int, tuple[slice | np.ndarray, ...]] = {}
        self._gamma: dict[int, np.ndarray] = {}  # (T, K) responsibilities
        self._n: dict[int, np.ndarray] = {}  # (K,) the image's topic counts, gamma summed over its tokens
        self._cell: dict[int, tuple[int, int]] = {}
        self._by_cell: dict[tuple[int, int], list[int]] = {}
        self._nbrs: dict[int, list[int]] = {}

    # -- neighbourhoods ---------------------------------------------------------------------
    def neighbours(self, key: int) -> list[int]:
        return self._nbrs[key]

    def _link(self, key: int, cell: tuple[int, int]) -> None:
        r = self.config.neighbour_cells
        found: list[int] = []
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
        """``key`` leaves its cell and every neighbour list that holds it. Not only the lists of the images
        its own list holds: the lists are capped one by one, so an image can hold ``key`` after ``key``'s
        list dropped it. Every list that can hold it belongs to an image within ``neighbour_cells`` of its
        cell (the relation is by distance), so those are the lists searched."""
        cell = self._cell[key]
        self._by_cell[cell].remove(key)
        if not self._by_cell[cell]:
            del self._by_cell[cell]
        del self._nbrs[key]
        r = self.config.neighbour_cells
        for dx in range(-r, r + 1):
            for dy in range(-r, r + 1):
                for j in self._by_cell.get((cell[0] + dx, cell[1] + dy), ()):
                    if key in self._nbrs[j]:
                        self._nbrs[j].remove(key)

    def _neighbour_counts(self, key: int) -> np.ndarray:
        """(K,) lambda * the neighbours' mean topic counts (0 without neighbours)."""
        nbrs = self._nbrs[key]
        if not nbrs or self.config.neighbour_weight == 0:
            return np.zeros(self.k)
        return self.config.neighbour_weight * np.mean([self._n[j] for j in nbrs], axis=0)

    def prior(self, key: int) -> np.ndarray:
        """(K,) the mixture prior of image ``key``: alpha_topic on active topics + lambda * neighbours' mean."""
        return np.where(self.active, self.config.topic_alpha, 0.0) + self._neighbour_counts(key)

    # -- tokens -----------------------------------------------------------------------------
    def _single_words(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(word id, type, V_type * beta) of each token when every token has one word (token="word")."""
        if self._compiled:  # the study's: the same index in one call
            from corobot.vehicle.perception_words_kernel import one_word_index

            ok, wid, ty = one_word_index(np.ascontiguousarray(w, dtype=np.int64))
            return (wid, ty, self.vocab[ty] * self.config.beta) if ok else None
        present = w >= 0
        if not (present.sum(1) == 1).all():
            return None
        ty = present.argmax(1)
        return w.max(1), ty, self.vocab[ty] * self.config.beta

    def _put_words(self, key: int, words: np.ndarray, index: tuple | None = None, same_rows: bool = False) -> None:
        """Every write of an image's tokens: the words, their one-word index (``index`` when known) and their
        rows per type stay together (``same_rows``: the tokens' types are as before, so are those rows).
        ``words`` becomes the model's own (:meth:`requantise` writes it in place)."""
        self._words[key] = words
        self._single[key] = self._single_words(words) if index is None else index
        if not same_rows:
            self._rows.pop(key, None)

    def _rows_of_type(self, key: int, word_type: int) -> slice | np.ndarray:
        """Image ``key``'s tokens with a word of type ``word_type`` (see ``_rows``)."""
        rows = self._rows.get(key)
        if rows is None:
            w = self._words[key]
            rows = self._rows[key] = tuple(_rows_of(w[:, m] >= 0) for m in range(w.shape[1]))
        return rows[word_type]

    # -- inference --------------------------------------------------------------------------
    def _infer(self, key: int, n_iter: int) -> None:
        if self._compiled and self._single[key] is not None:  # the study's: one compiled call, the same bits
            self._infer_compiled(key, n_iter)
            return
        c = self.config
        w, g, index = self._words[key], self._gamma[key], self._single[key]
        free = np.flatnonzero(~self.active)
        offered = self.active.copy()
        newborn = -1
        if len(free):
            newborn = int(free[0])
            offered[newborn] = True
        a = self.prior(key)
        if newborn >= 0:
            a[newborn] += c.new_topic
        n_i = g.sum(0)
        present = w >= 0
        single = index is not None
        if index is not None:  # one word per token (token="word"): its id and type, for one gather per sweep
            wid, ty, vb = index
            vbeta = vb[:, None]
        for _ in range(n_iter):
            p = np.maximum(n_i[None] - g, 0.0) + a
            if single:
                nt = np.maximum(self.n_tk[ty] - g, 0.0)
                p *= (np.maximum(self.n_wk[wid] - g, 0.0) + c.beta) / (nt + vbeta)
            for m, v in enumerate(self.vocab if not single else ()):  # each type's word the token has
                rows = present[:, m]
                if rows.all():
                    nt = np.maximum(self.n_tk[m][None] - g, 0.0)
                    p *= (np.maximum(self.n_wk[w[:, m]] - g, 0.0) + c.beta) / (nt + v * c.beta)
                elif rows.any():
                    gm = g[rows]
                    nt = np.maximum(self.n_tk[m][None] - gm, 0.0)
                    p[rows] *= (np.maximum(self.n_wk[w[rows, m]] - gm, 0.0) + c.beta) / (nt + v * c.beta)
            p[:, ~offered] = 0.0
            p /= p.sum(1, keepdims=True)
            self._move(w, p - g, index)
            g = p
            n_i = g.sum(0)
        if newborn >= 0:
            if n_i[newborn] >= c.birth_tokens or not self.active.any():  # the first topic is always born
                self.active[newborn] = True
                self.n_births += 1
            elif n_i[newborn] > 0 and self.active.any():  # not born: its mass goes back to the active topics
                p = self._without(g, ~self.active)
                self._move(w, p - g, index)
                g = p
        self._gamma[key] = g
        self._n[key] = g.sum(0)
        self._free_dead()

    def _infer_compiled(self, key: int, n_iter: int) -> None:
        """:meth:`_infer` for one-word tokens as :func:`vehicle.perception_words_kernel.infer_image` does it."""
        from corobot.vehicle.perception_words_kernel import infer_image

        c, nbrs = self.config, self._nbrs[key]
        counts = np.array([self._n[j] for j in nbrs]) if nbrs else np.zeros((0, self.k))
        wid, ty, vb = self._single[key]  # type: ignore[misc]  # one-word tokens: checked by the caller
        g, n, born, dead = infer_image(
            self.n_wk, self.n_tk, wid, ty, vb, self._gamma[key], counts, self.active, c.topic_alpha,
            c.neighbour_weight, c.new_topic, c.birth_tokens, c.beta, n_iter,
        )  # fmt: skip
        self.n_births += born
        self._gamma[key], self._n[key] = g, n
        if dead:
            self._free_dead()

    def _without(self, g: np.ndarray, gone: np.ndarray) -> np.ndarray:
        """``g`` with the topics ``gone`` taken out, rows renormalised (uniform over the rest if empty)."""
        p = g.copy()
        p[:, gone] = 0.0
        s = p.sum(1, keepdims=True)
        rest = ~gone & self.active
        return np.where(s > 0, p / np.where(s > 0, s, 1.0), rest / max(rest.sum(), 1))

    def _move(self, w: np.ndarray, delta: np.ndarray, index: tuple | None = None) -> None:
        """Add ``delta`` (T, K) to the counts of the tokens' words ``w`` (T, n_types; -1: no word of that
        type) (a one-hot product: repeated words add up, as ``np.add.at`` would, at a tenth of its cost).
        ``index``: ``w``'s one-word index (:meth:`_single_words`) when known."""
        index = self._single_words(w) if index is None else index
        if index is not None:  # one word per token: one weighted count for the words, one for types
            wid, ty, _ = index
            if self._compiled:
                from corobot.vehicle.perception_words_kernel import move_counts

                move_counts(self.n_wk, self.n_tk, wid, ty, delta)  # the two bincounts' sums, compiled
                return
            self.n_wk += _scatter(wid, delta, len(self.n_wk))
            self.n_tk += _scatter(ty, delta, len(self.n_tk))
            return
        hot = np.zeros((len(self.n_wk), len(w)))
        tokens = np.arange(len(w))
        for m in range(w.shape[1]):
            rows = w[:, m] >= 0
            hot[w[rows, m], tokens[rows]] += 1.0
            self.n_tk[m] += delta[rows].sum(0)
        self.n_wk += hot @ delta

    def recount(self, word_type: int) -> None:
        """The word-topic counts of one type again from the tokens' words and responsibilities (after that
        type's vocabulary moved; the type's topic totals do not change)."""
        lo, hi = int(self.offset[word_type]), int(self.offset[word_type] + self.vocab[word_type])
        self.n_wk[lo:hi] = 0.0
        keys = list(self._gamma)
        if not keys:
            return
        rows = [self._rows_of_type(k, word_type) for k in keys]
        w = np.concatenate([self._words[k][r, word_type] for k, r in zip(keys, rows)])
        g = np.concatenate([self._gamma[k][r] for k, r in zip(keys, rows)])
        self.n_wk[lo:hi] = _scatter(w - lo, g, hi - lo)

    def requantise(self, word_type: int, keys: list[int], ids: np.ndarray) -> None:
        """Images ``keys``' words of one type now read as ``ids`` (one row per key, in patch order, in
        either token layout; a refined vocabulary); the type's word-topic counts are recounted."""
        for key, words in zip(keys, ids):  # in place: the model owns its arrays (see _put_words)
            rows = self._rows_of_type(key, word_type)
            self._words[key][rows, word_type] = words
            index = self._single[key]
            if index is not None:  # the layout is unchanged: the type's tokens take the new ids
                index[0][rows] = words
        self.recount(word_type)

    def _free_dead(self) -> None:
        dead = self.active & (self.n_tk.max(0) < 0.5)
        if dead.any():
            for key, g in self._gamma.items():
                if g[:, dead].any():
                    p = self._without(g, dead)
                    self._move(self._words[key], p - g, self._single[key])
                    self._gamma[key] = p
                    self._n[key] = p.sum(0)
            self.active &= ~dead
            self.n_wk[:, dead] = 0.0
            self.n_tk[:, dead] = 0.0

    def add(self, key: int, cell: tuple[int, int], words: np.ndarray) -> None:
        """One new image's tokens (T, n_types): linked to its neighbours, topics inferred (one may be born)."""
        words = np.array(words, dtype=np.int64).reshape(len(words), -1)  # a copy: the model's own
        self._put_words(key, words)
        self._gamma[key] = np.zeros((len(words), self.k))
        self._n[key] = np.zeros(self.k)
        self._cell[key] = (int(cell[0]), int(cell[1]))
        self._link(key, self._cell[key])
        self._infer(key, self.config.cvb_iter)

    def refresh(self, key: int) -> None:
        self._infer(key, self.config.refresh_iter)

    def set_words(self, key: int, words: np.ndarray) -> None:
        """Image ``key``'s tokens now read as ``words`` (a re-description or a refined vocabulary)."""
        words = np.array(words, dtype=np.int64).reshape(len(words), -1)  # a copy: the model's own
        g, old = self._gamma[key], self._single[key]
        if self._compiled and old is not None:  # the study's: the same two moves in one compiled call
            from corobot.vehicle.perception_words_kernel import rewrite_counts

            index = self._single_words(words)
            if index is not None:
                same = np.array_equal(index[1], old[1])  # a re-description: each token keeps its type
                rewrite_counts(self.n_wk, self.n_tk, old[0], old[1], index[0], index[1], g)
                self._put_words(key, words, index, same_rows=same)
                return
        self._move(self._words[key], -g, self._single[key])
        self._put_words(key, words)
        self._move(words, g, self._single[key])

    def remove(self, key: int) -> None:
        """Forget image ``key``: its tokens leave the topics, it leaves its neighbourhoods."""
        self._move(self._words[key], -self._gamma[key], self._single[key])
        self._unlink(key)
        for d in (self._words, self._single, self._gamma, self._n, self._cell):
            del d[key]
        self._rows.pop(key, None)
        self._free_dead()

    def z(self, key: int) -> np.ndarray:
        """(K,) image ``key``'s posterior mean mixture: sums to 1, > 0."""
        v = self._n[key] + self._neighbour_counts(key) + self.config.alpha
        return v / v.sum()

    def z_many(self, keys: list[int]) -> np.ndarray:
        """(m, K) :meth:`z` of each of ``keys``, the neighbours' means in one pass."""
        pos = {k: i for i, k in enumerate(self._n)}
        n_all = np.stack(list(self._n.values()))
        lens = np.array([len(self._nbrs[k]) for k in keys])
        nbr = np.zeros((len(keys), self.k))
        if lens.any() and self.config.neighbour_weight > 0:
            idx = np.array([pos[j] for k in keys for j in self._nbrs[k]], dtype=np.intp)
            starts = np.r_[0, np.cumsum(lens)[:-1]]
            has = lens > 0
            nbr[has] = np.add.reduceat(n_all[idx], starts[has], axis=0) / lens[has, None]
            nbr *= self.config.neighbour_weight
        v = n_all[[pos[k] for k in keys]] + nbr + self.config.alpha
        return v / v.sum(1, keepdims=True)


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
        self.codebooks = self._new_codebooks()
        self.topics = WordTopicModel(config, (v,) * N_TYPES)
        self._cells: deque[tuple[int, int]] = deque(maxlen=config.max_images)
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
        return describe_stack(stack, self.config, self.flat_field, np.ones(15))

    def _words(self, features: np.ndarray) -> np.ndarray:
        """(n, 15) patch descriptors -> (n, 3) global word ids, a column per type."""
        books = zip(self.codebooks, word_features(features))  # compiled nearest centres in the study's path
        return np.stack([book._nearest(f) + self.topics.offset[t] for t, (book, f) in enumerate(books)], -1)

    def _tokens(self, words: np.ndarray) -> np.ndarray:
        """(n, 3) an image's words -> its tokens: the same (``token="patch"``), or (3 n, 3) with one word per
        row and -1 elsewhere (``token="word"``: each word its own token, type by type)."""
        if self.config.token == "patch":
            return words
        n = len(words)
        out = np.full((N_TYPES * n, N_TYPES), -1, dtype=np.int64)
        for m in range(N_TYPES):
            out[m * n : (m + 1) * n, m] = words[:, m]
        return out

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
        # a cell of None (no position) gets a cell of its own no other image shares
        where = (-(10**9) - key, 0) if cell is None else (int(cell[0]), int(cell[1]))
        self._keys.append(key)
        self._cells.append(where)
        self.n_images += 1
        refined = self.n_images % c.refine_every == 0
        # the step's words in one pass: the re-described images' (before a refinement re-quantises one type
        # of all) and, unless the vocabulary is refined first, the new image's
        batch = [self._features[i] for i in again] + ([] if refined else [features])
        words = self._words(np.concatenate(batch)).reshape(len(batch), len(features), -1) if batch else None
        for i, w in zip(again, () if words is None else words):
            self.topics.set_words(self._keys[i], self._tokens(w))
        if refined:
            self._refine_vocabulary()
        self.topics.add(
            key, where, self._tokens(words[-1] if words is not None and not refined else self._words(features))
        )
        if not refined:  # a refinement step has done its share of the work: no refreshes (bounded step time)
            nbrs = self.topics.neighbours(key)[-c.redescribe_per_step :]
            for k in dict.fromkeys([*(self._keys[i] for i in again), *nbrs]):
                self.topics.refresh(k)
        return refined

    def _new_codebooks(self) -> list[PatchTopicModel]:
        c = self.config
        return [
            PatchTopicModel(dataclasses.replace(c, n_topics=c.vocab_size, seed=c.seed + 101 * t, model="kmeans"))
            for t in range(N_TYPES)
        ]

    def _rebuilds_now(self) -> bool:
        """True at images refine_every * 2^j up to ``rebuild_until`` (and before the memory forgets any
        image): the vocabulary and the topics start over."""
        n, every = self.n_images, self.config.refine_every
        # never once an image was forgotten: the z it left behind is in the topics' present numbering
        return (
            n <= min(self.config.rebuild_until, self.config.max_images)
            and n % every == 0
            and ((n // every) & (n // every - 1)) == 0
        )

    def _rebuild(self, every: np.ndarray) -> None:
        """A vocabulary learned afresh from ``every`` (k-means++ and Lloyd) and the topics re-inferred image by
        image in the order seen: the first vocabulary, seeded on one image, describes that image's texture
        in fine detail and the rest coarsely; topics fitted on it would keep that bias."""
        self.codebooks = self._new_codebooks()
        for book, f in zip(self.codebooks, word_features(every)):
            book.partial_fit(f)  # k-means++ on the sample
            book.refine(f)
        self.topics = WordTopicModel(self.config, (self.config.vocab_size,) * N_TYPES)
        for key, cell, f in zip(list(self._keys)[:-1], list(self._cells)[:-1], self._features):
            self.topics.add(key, cell, self._tokens(self._words(f)))

    def _refine_vocabulary(self) -> None:
        stack = np.stack(list(self._features))  # (images, patches, 15), oldest first; the newest is last
        every = stack.reshape(-1, stack.shape[-1])
        if len(every) > self.config.codebook_patches:
            every = every[self._rng.choice(len(every), self.config.codebook_patches, replace=False)]
        if self._rebuilds_now():
            self._rebuild(every)
            return
        # one codebook per refinement, in turn (a third of the work per step; each still every 30 images)
        t = (self.n_images // self.config.refine_every) % N_TYPES
        self.codebooks[t].refine(type_features(every, t))
        # every remembered image's words of that type quantised again in one pass (the newest is added after)
        keys = [k for k in self._keys if k in self.topics._words]
        if keys:
            n_patches = stack.shape[1]
            features = type_features(stack[: len(keys)], t).reshape(len(keys) * n_patches, -1)
            del stack, every  # freed before the recount allocates its own: a lower peak of memory
            ids = self.codebooks[t]._nearest(features)
            del features
            self.topics.requantise(t, keys, (ids + self.topics.offset[t]).reshape(len(keys), -1))

    def z_latest(self) -> np.ndarray:
        return self.topics.z(self._keys[-1])

    def z_oldest(self) -> np.ndarray:
        return self.topics.z(self._keys[0])

    def z_recent(self) -> np.ndarray:
        """(m, K) current z of the remembered images, oldest first."""
        return self.topics.z_many(list(self._keys))
