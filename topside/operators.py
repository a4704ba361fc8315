"""Operator backends: who answers "is this image interesting?" at the topside station.

Theory of operation
-------------------
Every backend has the same non-blocking interface, so the station core can
tick it like any other sans-IO component:

* ``ask(request, now)`` -- hand over a :class:`~shared.messages.LabelRequest`
  at mission time ``now`` (seconds). Never blocks. Asking twice for the same
  ``image_id`` is harmless (the second ask is ignored while the first is
  pending).
* ``poll(now) -> list[(image_id, interesting)]`` -- the answers that are ready
  at ``now``. Each question is answered at most once.
* ``name`` -- 1-64 printable chars, written into ``Label.operator``.
* ``observe(message, now)`` -- optional: every message the station hears from
  the vehicle (LabelRequest, Telemetry, MissionStatus, Heartbeat, Ack), for a
  backend that shows the mission to a person (the web console's map, state
  and link status). Never blocks; bots do not have it.

Scripted bots are built by composition around :class:`OracleOperator`, which
answers immediately from the world's true interest map::

    intermittent( slow( noisy( oracle ) ) )

* :class:`NoisyOperator` flips each answer with probability ``epsilon``;
* :class:`SlowOperator` hands a question on only after a random delay;
* :class:`IntermittentOperator` is "away" for alternating periods: questions
  asked while away wait, and nothing is answered until the operator is back.

All randomness comes from ``numpy.random.Generator`` objects seeded from one
``seed`` (one independent child stream per layer), so a bot's answers and
delays depend only on the seed and the sequence of calls. No backend reads a
clock: time is the ``now`` it is handed (mission seconds).

:class:`TerminalOperator` (``manual``) asks a human on the terminal: a reader
thread collects ``y``/``n`` answers from stdin; ``poll`` only drains what it
has read. ``web`` is :class:`topside.web.WebOperator`: a labelling page served
by a background HTTP thread.

:class:`ImageOperator` (``image``) judges from the received image alone, as a
person must: a :class:`topside.judge.TextureJudge` fitted on full-resolution
example images of each texture (``--examples``; never the truth map) labels
the picture the station holds -- the thumbnail, with every refinement layer
that has arrived (``observe`` sees them). Its label noise comes from the link.
With ``refine_margin`` > 0 it asks for "more detail" (``detail_wanted``) of an
image whose score is within the margin of 0.5, and answers once that layer
arrives or, after ``refine_wait_s`` without it, from what it has.
"""

from __future__ import annotations

import logging
import math
import queue
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Protocol, TextIO

import numpy as np

from corobot.shared.errors import ConfigError, CorobotError, MapError
from corobot.shared.messages import LabelRequest
from corobot.shared.world_file import read_world

__all__ = [
    "Operator",
    "OperatorError",
    "OperatorSpec",
    "OracleOperator",
    "NoisyOperator",
    "SlowOperator",
    "IntermittentOperator",
    "TerminalOperator",
    "ImageOperator",
    "load_interest_map",
    "build_operator",
    "BOT_KINDS",
    "HUMAN_KINDS",
    "OPERATOR_KINDS",
    "DELAY_DISTS",
    "parse_operator_kinds",
]

log = logging.getLogger(__name__)

#: Layers a scripted bot may combine with ``+`` (``noisy+slow``); all sit on the oracle.
BOT_KINDS: tuple[str, ...] = ("oracle", "noisy", "slow", "intermittent")
#: Human operators: ``manual`` (terminal prompt), ``web`` (a labelling page, :mod:`topside.web`); never combined.
HUMAN_KINDS: tuple[str, ...] = ("manual", "web")
#: ``image``: judges from the received image alone (topside/judge.py); never combined.
IMAGE_KINDS: tuple[str, ...] = ("image",)
OPERATOR_KINDS: tuple[str, ...] = BOT_KINDS + HUMAN_KINDS + IMAGE_KINDS
DELAY_DISTS: tuple[str, ...] = ("exponential", "lognormal", "fixed")

Answer = tuple[int, bool]


class OperatorError(CorobotError):
    """The operator backend cannot answer a request (e.g. its cell is outside the world map)."""


class Operator(Protocol):
    name: str

    def ask(self, request: LabelRequest, now: float) -> None:
        """Queue ``request`` (asked at mission time ``now``); never blocks."""

    def poll(self, now: float) -> list[Answer]:
        """Answers ready at ``now``: ``[(image_id, interesting), ...]``."""

    # Optional (looked up with getattr; a Protocol cannot say so):
    # def observe(self, message: Message, now: float) -> None:
    #     """A message heard from the vehicle at mission time ``now``, to show; never blocks."""


# --------------------------------------------------------------------------
# The world's truth
# --------------------------------------------------------------------------


def load_interest_map(path: str | Path | None) -> np.ndarray:
    """The bool ``(nx, ny)`` interest map (the hidden truth) of the world file at ``path``
    (:func:`shared.world_file.read_world`). ConfigError (field ``world``) naming what is wrong."""
    if path is None or str(path) == "":
        raise ConfigError(
            "world",
            "the oracle-based bots need --world PATH (the world file the simulator wrote, with its 'interest' map)",
        )
    try:
        return read_world(path).interest
    except MapError as exc:
        raise ConfigError("world", str(exc)) from None


class OracleOperator:
    """Answers immediately with the true interest of the request's cell: ``interest[cell_ix, cell_iy]``."""

    def __init__(self, interest: np.ndarray, *, source: str = "world map", name: str = "oracle") -> None:
        self.interest = np.asarray(interest, dtype=bool)
        self.source = source
        self.name = name
        self._ready: dict[int, bool] = {}

    def truth(self, request: LabelRequest) -> bool:
        nx, ny = self.interest.shape
        if not (request.cell_ix < nx and request.cell_iy < ny):
            raise OperatorError(
                f"LabelRequest image {request.image_id}: cell ({request.cell_ix}, {request.cell_iy}) is outside "
                f"the {nx}x{ny} interest map from {self.source}; is --world the map the vehicle explores?"
            )
        return bool(self.interest[request.cell_ix, request.cell_iy])

    def ask(self, request: LabelRequest, now: float) -> None:
        self._ready.setdefault(request.image_id, self.truth(request))

    def poll(self, now: float) -> list[Answer]:
        out = list(self._ready.items())
        self._ready.clear()
        return out


class NoisyOperator:
    """Flips each of ``inner``'s answers independently with probability ``epsilon``."""

    def __init__(self, inner: Operator, epsilon: float, rng: np.random.Generator) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ConfigError("epsilon", f"must be in [0, 1], got {epsilon!r}")
        self.inner, self.epsilon, self.rng = inner, float(epsilon), rng
        self.name = f"noisy+{inner.name}"
        self.flipped = 0

    def ask(self, request: LabelRequest, now: float) -> None:
        self.inner.ask(request, now)

    def poll(self, now: float) -> list[Answer]:
        out = []
        for image_id, interesting in self.inner.poll(now):
            if self.rng.random() < self.epsilon:
                interesting = not interesting
                self.flipped += 1
            out.append((image_id, interesting))
        return out


def delay_sampler(dist: str, mean_s: float, rng: np.random.Generator, sigma: float = 0.5):
    """A function returning delays (mission s) with mean ``mean_s``.

    ``exponential``: Exp(mean); ``lognormal``: exp(N(mu, sigma)) with ``mu`` chosen
    so the mean is ``mean_s``; ``fixed``: always ``mean_s``.
    """
    if not (math.isfinite(mean_s) and mean_s >= 0):
        raise ConfigError("delay_s", f"must be >= 0, got {mean_s!r}")
    if dist == "exponential":
        return lambda: float(rng.exponential(mean_s)) if mean_s > 0 else 0.0
    if dist == "lognormal":
        if not sigma > 0:
            raise ConfigError("delay_sigma", f"must be > 0, got {sigma!r}")
        if mean_s == 0:
            return lambda: 0.0
        mu = math.log(mean_s) - sigma * sigma / 2.0
        return lambda: float(rng.lognormal(mu, sigma))
    if dist == "fixed":
        return lambda: float(mean_s)
    raise ConfigError("delay_dist", f"must be one of {', '.join(DELAY_DISTS)}, got {dist!r}")


class SlowOperator:
    """Hands each question to ``inner`` only ``sample()`` mission seconds after it was asked."""

    def __init__(self, inner: Operator, sample) -> None:
        self.inner, self.sample = inner, sample
        self.name = f"slow+{inner.name}"
        self._due: dict[int, tuple[float, LabelRequest]] = {}
        self.delays: list[float] = []  # every delay drawn, for tests and logs

    def ask(self, request: LabelRequest, now: float) -> None:
        if request.image_id in self._due:
            return
        delay = self.sample()
        self.delays.append(delay)
        self._due[request.image_id] = (now + delay, request)

    def poll(self, now: float) -> list[Answer]:
        ready = sorted((due, iid) for iid, (due, _) in self._due.items() if due <= now)
        for _, iid in ready:
            _, request = self._due.pop(iid)
            self.inner.ask(request, now)
        return self.inner.poll(now)

    def next_due(self) -> float | None:
        return min((due for due, _ in self._due.values()), default=None)


class IntermittentOperator:
    """Present for ``present_s``, then absent for ``absent_s``, alternating from mission time 0.

    While absent, questions wait (they reach ``inner`` when the operator is
    back) and nothing is answered; so a slow operator's clock starts only when
    they are present to read the question.
    """

    def __init__(self, inner: Operator, present_s: float, absent_s: float, phase_s: float = 0.0) -> None:
        if not present_s > 0:
            raise ConfigError("present_s", f"must be > 0, got {present_s!r}")
        if not absent_s >= 0:
            raise ConfigError("absent_s", f"must be >= 0, got {absent_s!r}")
        self.inner, self.present_s, self.absent_s, self.phase_s = inner, float(present_s), float(absent_s), phase_s
        self.name = f"intermittent+{inner.name}"
        self._waiting: dict[int, LabelRequest] = {}

    def present(self, now: float) -> bool:
        period = self.present_s + self.absent_s
        return ((now - self.phase_s) % period) < self.present_s

    def ask(self, request: LabelRequest, now: float) -> None:
        if self.present(now):
            self.inner.ask(request, now)
        else:
            self._waiting.setdefault(request.image_id, request)

    def poll(self, now: float) -> list[Answer]:
        if not self.present(now):
            return []
        for request in self._waiting.values():
            self.inner.ask(request, now)
        self._waiting.clear()
        return self.inner.poll(now)


class TerminalOperator:
    """A human at a terminal: one question at a time, answered with ``y`` or ``n`` on stdin.

    The prompt names the image file (``<data>/images/<id>.jpg``) to open. A
    daemon thread reads stdin; ``poll`` drains its answers without blocking.
    """

    name = "manual-terminal"

    def __init__(self, images_dir: Path | str, stdin: TextIO | None = None, stdout: TextIO | None = None) -> None:
        self.images_dir = Path(images_dir)
        self.stdin = stdin if stdin is not None else sys.stdin
        self.stdout = stdout if stdout is not None else sys.stdout
        self._questions: list[LabelRequest] = []
        self._asked: set[int] = set()
        self._current: LabelRequest | None = None
        self._lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def _read(self) -> None:
        for line in self.stdin:
            self._lines.put(line)
        self._lines.put(None)

    def _prompt(self) -> None:
        if self._current is None and self._questions:
            self._current = self._questions.pop(0)
            r = self._current
            why = f"{r.selector}" + (f", utility {r.utility:.3g}" if r.utility is not None else "")
            print(
                f"\n[topside] image {r.image_id} at north {r.north_m:.1f} m, east {r.east_m:.1f} m "
                f"(cell {r.cell_ix},{r.cell_iy}; chosen by {why}): {self.images_dir / f'{r.image_id}.jpg'}\n"
                f"[topside] interesting? [y/n] ({len(self._questions)} more waiting) ",
                end="",
                file=self.stdout,
                flush=True,
            )

    def ask(self, request: LabelRequest, now: float) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._read, name="terminal-operator", daemon=True)
            self._thread.start()
        if request.image_id in self._asked:
            return
        self._asked.add(request.image_id)
        self._questions.append(request)
        self._prompt()

    def poll(self, now: float) -> list[Answer]:
        out: list[Answer] = []
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                break
            if line is None or self._current is None:
                continue
            text = line.strip().lower()
            if text in ("y", "yes", "1", "i"):
                out.append((self._current.image_id, True))
            elif text in ("n", "no", "0", "u"):
                out.append((self._current.image_id, False))
            else:
                print("[topside] please answer y or n: ", end="", file=self.stdout, flush=True)
                continue
            self._current = None
            self._prompt()
        return out


class ImageOperator:
    """Labels each image from the picture the station holds (see the module docstring)."""

    name = "image-judge"

    def __init__(self, judge, *, refine_margin: float = 0.0, refine_wait_s: float = 120.0) -> None:
        self.judge = judge
        self.refine_margin, self.refine_wait_s = float(refine_margin), float(refine_wait_s)
        self._base: dict[int, bytes] = {}
        self._layers: dict[int, list[bytes]] = {}
        self._waiting: dict[int, float] = {}  # image id -> give up waiting for a refinement at
        self._ready: list[Answer] = []
        self._wanted: list[int] = []
        self.undecodable = 0  # pictures it could not decode: answered "not interesting"

    def _picture(self, image_id: int):
        from corobot.shared.imagelayers import compose

        return compose(self._base[image_id], self._layers.get(image_id, []))

    def _score(self, image_id: int) -> float | None:
        try:
            return self.judge.score(self._picture(image_id))
        except ValueError:
            self.undecodable += 1
            return None

    def ask(self, request: LabelRequest, now: float) -> None:
        iid = request.image_id
        if iid in self._base:
            return
        self._base[iid] = request.jpeg
        score = self._score(iid)
        if score is not None and abs(score - 0.5) < self.refine_margin:
            self._waiting[iid] = now + self.refine_wait_s
            self._wanted.append(iid)
        else:
            self._ready.append((iid, bool(score is not None and score >= 0.5)))

    def observe(self, message, now: float) -> None:
        from corobot.shared.messages import Refinement

        if isinstance(message, Refinement) and message.image_id in self._base:
            layers = self._layers.setdefault(message.image_id, [])
            if message.layer == len(layers) + 1:
                layers.append(message.layer_data)
                if message.image_id in self._waiting:
                    self._waiting[message.image_id] = now  # answer now, from the refined picture

    def detail_wanted(self) -> list[int]:
        """Images it wants more of (each once); the station sends the DetailRequests."""
        out, self._wanted = self._wanted, []
        return out

    def poll(self, now: float) -> list[Answer]:
        for iid, due in list(self._waiting.items()):
            if due <= now:
                del self._waiting[iid]
                score = self._score(iid)
                self._ready.append((iid, bool(score is not None and score >= 0.5)))
        out, self._ready = self._ready, []
        return out


# --------------------------------------------------------------------------
# Building a backend from config
# --------------------------------------------------------------------------


def parse_operator_kinds(text: str) -> tuple[str, ...]:
    """``"noisy+slow"`` -> ``("noisy", "slow")``; ConfigError (field ``operator``) on unknown parts."""
    parts = tuple(p.strip() for p in str(text).split("+") if p.strip())
    if not parts:
        raise ConfigError("operator", f"expected one of {', '.join(OPERATOR_KINDS)}, got {text!r}")
    for p in parts:
        if p not in OPERATOR_KINDS:
            raise ConfigError(
                "operator",
                f"unknown operator {p!r} (known: {', '.join(OPERATOR_KINDS)}; bots combine with '+', e.g. noisy+slow)",
            )
    for human in HUMAN_KINDS + IMAGE_KINDS:
        if human in parts and len(parts) > 1:
            raise ConfigError("operator", f"{human} cannot be combined with other operators")
    if len(set(parts)) != len(parts):
        raise ConfigError("operator", f"repeated part in {text!r}")
    return parts


@dataclass(frozen=True, slots=True, kw_only=True)
class OperatorSpec:
    """What :func:`build_operator` needs (a view of the station config)."""

    kinds: tuple[str, ...]
    world: str | None = None
    seed: int = 0
    epsilon: float = 0.1
    delay_s: float = 30.0
    delay_dist: str = "exponential"
    delay_sigma: float = 0.5
    present_s: float = 600.0
    absent_s: float = 300.0
    images_dir: str = "."
    examples: str | None = None  # image: the examples .npz its judge learns from
    refine_margin: float = 0.1  # image: asks for more detail when its score is within this of 0.5
    web_host: str = "127.0.0.1"  # web: address the labelling page listens on
    web_port: int = 8080  # web: its TCP port; 0 picks a free one (logged)


def build_operator(spec: OperatorSpec, interest: np.ndarray | None = None) -> Operator:
    """The backend for ``spec`` (``interest`` overrides loading ``spec.world``)."""
    kinds: Iterable[str] = spec.kinds
    if tuple(kinds) == ("manual",):
        return TerminalOperator(spec.images_dir)
    if tuple(kinds) == ("web",):
        from corobot.topside.web import WebOperator  # the HTTP server starts on the backend's first use

        return WebOperator(spec.images_dir, host=spec.web_host, port=spec.web_port)
    if tuple(kinds) == ("image",):
        if not spec.examples:
            raise ConfigError(
                "examples",
                "--operator image needs --examples NPZ (example images of each texture; "
                "corobot rehearse writes examples.npz)",
            )
        from corobot.topside.judge import TextureJudge

        return ImageOperator(TextureJudge.from_file(spec.examples), refine_margin=spec.refine_margin)
    if interest is None:
        interest = load_interest_map(spec.world)
    noise_ss, delay_ss = np.random.SeedSequence(spec.seed).spawn(2)
    op: Operator = OracleOperator(interest, source=str(spec.world or "the given map"))
    if "noisy" in kinds:
        op = NoisyOperator(op, spec.epsilon, np.random.default_rng(noise_ss))
    if "slow" in kinds:
        op = SlowOperator(
            op, delay_sampler(spec.delay_dist, spec.delay_s, np.random.default_rng(delay_ss), spec.delay_sigma)
        )
    if "intermittent" in kinds:
        op = IntermittentOperator(op, spec.present_s, spec.absent_s)
    if len(op.name) > 64:
        op.name = op.name[:64]
    return op
