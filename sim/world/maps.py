"""Simulated worlds: topic maps and the binary interest maps drawn from them.

Theory of operation
-------------------
A *topic map* Z is what the robot would see everywhere: for each grid cell
``(ix, iy)`` (``ix`` = north cell index, ``iy`` = east cell index) a probability
distribution ``z(x)`` over ``d`` topics. The paper's first experiment uses a
random Voronoi partition whose regions each carry one topic, with topic
concentration high at region centres and mixed near boundaries
(:func:`voronoi_topic_map`). Real-image and user-supplied maps live in
:mod:`sim.world.image_maps`.

A *world* adds the operator's hidden taste: an interest profile ``p`` with
``p_k`` = probability a cell of pure topic ``k`` is interesting, and a binary
interest map ``R(x) ~ Bernoulli(p . z(x))`` drawn once. The reward model the
robot learns, ``g(z)``, tries to recover ``p . z`` from a few labels.

The profile is drawn from an *interest prior* (:class:`InterestPrior`, a
protocol parameter of a study, since the paper does not say how it drew its
worlds): ``uniform`` (``p_k ~ U(0, 1)``, the default: about half of every map
interesting), ``khot:K`` (K distinct topics, chosen uniformly, have ``p_k =
1``, the rest 0), ``bernoulli:Q`` (each topic independently has ``p_k = 1``
with probability Q, else 0; a world may have no interesting topic),
``beta:A,B`` (``p_k ~ Beta(A, B)``) or ``fixed:p1,...,pd`` (the same profile
in every world). ``uniform`` consumes the generator exactly as the original
``rng.random(d)`` did, so default worlds are bit for bit what they were.

Invariants
----------
* ``TopicMap.z`` is float64, shape ``(nx, ny, d)`` with ``nx, ny, d >= 2``,
  finite, non-negative, every cell summing to 1 within 1e-6, and read-only.
* ``World.profile`` is float64 ``(d,)`` in ``[0, 1]``; ``World.interest`` is
  bool ``(nx, ny)``; both read-only.
* Everything random comes from generators seeded by ``seed`` (``default_rng``
  or child streams of ``SeedSequence(seed)``): the same seed
  gives the same map / world bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from corobot.shared.errors import MapError

SUM_TOLERANCE = 1e-6

__all__ = [
    "InterestPrior",
    "TopicMap",
    "World",
    "make_world",
    "parse_interest_prior",
    "random_interest_profile",
    "validate_topic_map",
    "voronoi_topic_map",
]


def validate_topic_map(z: object, *, what: str = "topic map") -> np.ndarray:
    """Return ``z`` as a fresh C-contiguous float64 ``(nx, ny, d)`` array.

    Raises :class:`MapError` naming the first problem found: not 3-D, too small
    (``nx``/``ny`` < 2 or ``d`` < 2), not numeric, NaN/inf (first bad cell),
    negative values (first bad cell), or a cell not summing to 1 within 1e-6
    (first bad cell and its sum).
    """
    try:
        arr = np.array(z, dtype=np.float64, copy=True, order="C")
    except (TypeError, ValueError) as exc:
        raise MapError(f"{what}: not a numeric array ({exc})") from None
    if arr.ndim != 3:
        raise MapError(f"{what}: expected a 3-D array (nx, ny, n_topics), got {arr.ndim}-D with shape {arr.shape}")
    nx, ny, d = arr.shape
    if nx < 2 or ny < 2:
        raise MapError(f"{what}: grid must be at least 2x2 cells, got {nx}x{ny}")
    if d < 2:
        raise MapError(f"{what}: need at least 2 topics, got {d}")
    bad = ~np.isfinite(arr)
    if bad.any():
        ix, iy, k = np.argwhere(bad)[0]
        raise MapError(
            f"{what}: {int(bad.sum())} non-finite value(s); first at cell ({ix}, {iy}) topic {k}: {arr[ix, iy, k]}"
        )
    neg = arr < 0
    if neg.any():
        ix, iy, k = np.argwhere(neg)[0]
        raise MapError(
            f"{what}: {int(neg.sum())} negative value(s); first at cell ({ix}, {iy}) topic {k}: {arr[ix, iy, k]:.6g}"
        )
    sums = arr.sum(axis=2)
    off = np.abs(sums - 1.0) > SUM_TOLERANCE
    if off.any():
        ix, iy = np.argwhere(off)[0]
        raise MapError(
            f"{what}: {int(off.sum())} cell(s) do not sum to 1 (tolerance {SUM_TOLERANCE:g}); "
            f"first is cell ({ix}, {iy}) with sum {sums[ix, iy]:.9g}"
        )
    return arr


@dataclass(frozen=True, eq=False)
class TopicMap:
    """A validated, read-only topic map.

    ``z``: float64 ``(nx, ny, d)``; ``z[ix, iy]`` is the topic distribution of
    the cell ``ix`` cells north and ``iy`` cells east of the origin.
    """

    z: np.ndarray
    name: str = "map"

    def __post_init__(self) -> None:
        z = validate_topic_map(self.z, what=f"topic map {self.name!r}")
        z.flags.writeable = False
        # Frozen dataclass: the validated copy replaces whatever was passed, so
        # later edits to the caller's array cannot leak in.
        object.__setattr__(self, "z", z)

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)`` in cells."""
        return (int(self.z.shape[0]), int(self.z.shape[1]))

    @property
    def n_topics(self) -> int:
        return int(self.z.shape[2])

    def flat(self) -> np.ndarray:
        """Read-only ``(nx*ny, d)`` view; row ``ix*ny + iy`` is cell ``(ix, iy)``."""
        return self.z.reshape(-1, self.n_topics)

    def __repr__(self) -> str:
        nx, ny = self.shape
        return f"TopicMap(name={self.name!r}, shape=({nx}, {ny}), n_topics={self.n_topics})"


def voronoi_topic_map(
    seed: int,
    *,
    size: tuple[int, int] = (100, 100),
    n_topics: int = 8,
    n_regions: int = 30,
    smoothing_cells: float = 3.0,
) -> TopicMap:
    """The paper's Voronoi world: regions of one topic each, mixed at boundaries.

    ``n_regions`` seed points are uniform in the continuous grid
    ``[0, nx) x [0, ny)``; each region gets a topic uniform in ``range(n_topics)``.
    Cell ``x`` (centre at ``(ix + .5, iy + .5)``) gets
    ``z(x)_k = sum_r w_r [label_r = k] / sum_r w_r`` with
    ``w_r = exp(-(d_r - d_min) / smoothing_cells)``, ``d_r`` the distance in
    cells from ``x`` to seed ``r``. Subtracting ``d_min`` keeps the exponent
    <= 0 (no underflow to 0/0) and makes the mix depend only on how much
    farther the other seeds are: near a seed the nearest region dominates,
    on a boundary the two sides weigh equally.

    Defaults: 30 regions on 100x100 gives regions ~18 cells across, so a
    planner's few-cell look-ahead sees both pure interiors and mixed edges;
    ``smoothing_cells = 3`` makes the mixed band about 3-6 cells wide on each
    side, a small fraction of a region, so most cells still have one dominant
    topic ("smoothly varying concentration" rather than uniform mush).
    With 30 regions and 8 topics most topics appear; a topic may be absent
    from a given map, as in the paper's random draws.
    """
    nx, ny = (int(v) for v in size)
    if nx < 2 or ny < 2:
        raise MapError(f"voronoi_topic_map: size must be at least (2, 2), got {size}")
    if n_topics < 2:
        raise MapError(f"voronoi_topic_map: n_topics must be >= 2, got {n_topics}")
    if n_regions < 1:
        raise MapError(f"voronoi_topic_map: n_regions must be >= 1, got {n_regions}")
    if not smoothing_cells > 0:
        raise MapError(f"voronoi_topic_map: smoothing_cells must be > 0, got {smoothing_cells}")
    rng = np.random.default_rng(seed)
    seeds = rng.random((n_regions, 2)) * np.array([nx, ny])
    labels = rng.integers(0, n_topics, size=n_regions)

    cx, cy = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5, indexing="ij")
    cells = np.stack([cx.ravel(), cy.ravel()], axis=1)  # (nx*ny, 2)
    dist = np.linalg.norm(cells[:, None, :] - seeds[None, :, :], axis=2)  # (nx*ny, R)
    w = np.exp(-(dist - dist.min(axis=1, keepdims=True)) / smoothing_cells)
    onehot = np.eye(n_topics)[labels]  # (R, d)
    z = (w @ onehot) / w.sum(axis=1, keepdims=True)
    return TopicMap(z.reshape(nx, ny, n_topics), name=f"voronoi-{seed}")


def random_interest_profile(rng: np.random.Generator, n_topics: int) -> np.ndarray:
    """``p`` float64 ``(n_topics,)``, ``p_k ~ U(0, 1)``: P(pure topic k is interesting)."""
    return rng.random(n_topics)


PRIOR_KINDS = ("uniform", "khot", "bernoulli", "beta", "fixed")
PRIOR_HELP = (
    "uniform (p_k ~ U(0,1), the default), khot:K (K interesting topics), bernoulli:Q (each topic "
    "interesting with probability Q), beta:A,B (p_k ~ Beta(A,B)), fixed:p1,...,pd (one profile)"
)


@dataclass(frozen=True, slots=True, kw_only=True)
class InterestPrior:
    """How a world's interest profile ``p`` is drawn; ``spec`` is its canonical text (``str(prior)``).

    ``kind`` in :data:`PRIOR_KINDS`; ``params`` its numbers (K; Q; A, B; the profile; none for uniform).
    """

    kind: str = "uniform"
    params: tuple[float, ...] = ()

    def __str__(self) -> str:
        if self.kind == "uniform":
            return "uniform"
        return f"{self.kind}:" + ",".join(f"{v:g}" for v in self.params)

    def describe(self) -> str:
        """Words for a figure caption."""
        if self.kind == "uniform":
            return "interest p_k ~ U(0,1)"
        if self.kind == "khot":
            k = int(self.params[0])
            return f"{k} interesting topic{'s' if k != 1 else ''} (p_k = 1, others 0)"
        if self.kind == "bernoulli":
            return f"each topic interesting w.p. {self.params[0]:g} (p_k = 1, else 0)"
        if self.kind == "beta":
            return f"interest p_k ~ Beta({self.params[0]:g}, {self.params[1]:g})"
        return "fixed interest profile " + ",".join(f"{v:g}" for v in self.params)

    def check(self, n_topics: int) -> None:
        """MapError naming what does not fit a ``n_topics``-topic map."""
        if self.kind == "khot" and not 1 <= self.params[0] <= n_topics:
            raise MapError(f"interest prior {self}: K must be in [1, {n_topics}] for {n_topics} topics")
        if self.kind == "fixed" and len(self.params) != n_topics:
            raise MapError(f"interest prior {self}: {len(self.params)} probabilities for a {n_topics}-topic map")

    def draw(self, rng: np.random.Generator, n_topics: int) -> np.ndarray:
        """``p`` float64 ``(n_topics,)`` in [0, 1]."""
        self.check(n_topics)
        if self.kind == "uniform":
            return random_interest_profile(rng, n_topics)  # the original draw: default worlds unchanged
        if self.kind == "khot":
            p = np.zeros(n_topics)
            p[rng.choice(n_topics, size=int(self.params[0]), replace=False)] = 1.0
            return p
        if self.kind == "bernoulli":
            return (rng.random(n_topics) < self.params[0]).astype(np.float64)
        if self.kind == "beta":
            return rng.beta(self.params[0], self.params[1], size=n_topics)
        return np.array(self.params, dtype=np.float64)


UNIFORM = InterestPrior()


def parse_interest_prior(spec: str | InterestPrior) -> InterestPrior:
    """``"khot:2"`` -> InterestPrior(kind="khot", params=(2.0,)); MapError naming what is wrong."""
    if isinstance(spec, InterestPrior):
        return spec
    text = str(spec).strip().lower()
    kind, _, rest = text.partition(":")
    if kind not in PRIOR_KINDS:
        raise MapError(f"interest prior {spec!r}: unknown kind {kind!r}; choose {PRIOR_HELP}")
    try:
        params = tuple(float(v) for v in rest.split(",")) if rest.strip() else ()
    except ValueError:
        raise MapError(f"interest prior {spec!r}: parameters must be numbers, got {rest!r}") from None
    want = {"uniform": 0, "khot": 1, "bernoulli": 1, "beta": 2}
    if kind in want and len(params) != want[kind]:
        form = {"uniform": "uniform", "khot": "khot:K", "bernoulli": "bernoulli:Q", "beta": "beta:A,B"}[kind]
        raise MapError(f"interest prior {spec!r}: expected {form}")
    if not all(np.isfinite(params)):
        raise MapError(f"interest prior {spec!r}: parameters must be finite")
    if kind == "khot" and (params[0] != int(params[0]) or params[0] < 1):
        raise MapError(f"interest prior {spec!r}: K must be a whole number >= 1")
    if kind == "bernoulli" and not 0 <= params[0] <= 1:
        raise MapError(f"interest prior {spec!r}: Q must be a probability in [0, 1]")
    if kind == "beta" and not (params[0] > 0 and params[1] > 0):
        raise MapError(f"interest prior {spec!r}: A and B must be > 0")
    if kind == "fixed":
        if len(params) < 2:
            raise MapError(f"interest prior {spec!r}: expected fixed:p1,...,pd with one probability per topic")
        if any(not 0 <= v <= 1 for v in params):
            raise MapError(f"interest prior {spec!r}: every p_k must be a probability in [0, 1]")
    return InterestPrior(kind=kind, params=params)


def _validate_profile(profile: object, n_topics: int) -> np.ndarray:
    try:
        p = np.array(profile, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise MapError(f"interest profile: not numeric ({exc})") from None
    if p.shape != (n_topics,):
        raise MapError(f"interest profile: expected shape ({n_topics},) for a {n_topics}-topic map, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise MapError(f"interest profile: non-finite entry at topic {int(np.argmin(np.isfinite(p)))}")
    out = (p < 0) | (p > 1)
    if out.any():
        k = int(np.argmax(out))
        raise MapError(f"interest profile: entries must be probabilities in [0, 1]; topic {k} is {p[k]:.6g}")
    return p


@dataclass(frozen=True, eq=False)
class World:
    """A topic map plus the operator's hidden interest.

    ``profile``: float64 ``(d,)`` in [0, 1]. ``interest``: bool ``(nx, ny)``,
    the ground-truth label the operator would give each cell's image.
    """

    topic_map: TopicMap
    profile: np.ndarray
    interest: np.ndarray

    def __post_init__(self) -> None:
        p = _validate_profile(self.profile, self.topic_map.n_topics)
        r = np.array(self.interest, copy=True)
        if r.shape != self.topic_map.shape:
            raise MapError(f"interest map: expected shape {self.topic_map.shape}, got {r.shape}")
        if r.dtype != np.bool_:
            if not np.isin(r, (0, 1)).all():
                raise MapError("interest map: values must be boolean (0/1)")
            r = r.astype(bool)
        p.flags.writeable = False
        r.flags.writeable = False
        object.__setattr__(self, "profile", p)
        object.__setattr__(self, "interest", r)

    @property
    def interest_probability(self) -> np.ndarray:
        """float64 ``(nx, ny)``: ``p . z(x)``, the Bernoulli rate of ``interest``."""
        return self.topic_map.z @ self.profile

    @property
    def shape(self) -> tuple[int, int]:
        return self.topic_map.shape


def make_world(
    topic_map: TopicMap, seed: int, profile: np.ndarray | None = None, prior: InterestPrior | str = UNIFORM
) -> World:
    """Draw ``profile`` (if None, from ``prior``) then ``interest``, all from ``seed``.

    The profile and the interest uniforms come from two independent child
    streams of ``np.random.SeedSequence(seed)``, so the uniforms behind
    ``interest`` depend on ``seed`` only: ``make_world(m, s)`` and
    ``make_world(m, s, profile=make_world(m, s).profile)`` are identical, and
    two profiles under one seed differ only where their rates differ (common
    random numbers for experiments).
    """
    profile_ss, interest_ss = np.random.SeedSequence(seed).spawn(2)
    if profile is None:
        profile = parse_interest_prior(prior).draw(np.random.default_rng(profile_ss), topic_map.n_topics)
    p = _validate_profile(profile, topic_map.n_topics)
    rate = topic_map.z @ p
    interest = np.random.default_rng(interest_ss).random(topic_map.shape) < rate
    return World(topic_map=topic_map, profile=p, interest=interest)
