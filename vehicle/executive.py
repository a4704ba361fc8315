"""The mission executive: Algorithm 1 of the paper as a pure step function.

Theory of operation: ``Executive.step(inputs)`` runs one turn of the loop --

1. observe: the image that arrived (if any) is mapped to z by the observation
   model, its cell marked visited, and it joins the unlabelled candidates;
2. learn: labels that arrived move their images to the training set and the
   reward model is refitted (only when something changed);
3. plan: candidate trajectories are drawn from motion primitives and scored by
   predicted reward over unvisited cells; the best is followed;
4. ask: if a request slot is free, the selector picks one of the
   ``max_candidates`` most recent unlabelled images and a :class:`QueryRequest`
   is emitted.

``step`` is ``finish_step(inp, plan_step(inp))``: steps 1-3 in
``plan_step`` (returning a :class:`StepPlan`), step 4 in ``finish_step``.
Only step 4 depends on the selector, and a selection among one candidate
(:meth:`selection_candidates` tells how many there are) picks it whatever the
selector; so the study runs the rollouts of every selector as one until a
selection has two and forks them there (:func:`sim.study.rollout.run_missions`).

It does no I/O and reads no clock: time comes in ``StepInput.now_s`` and the
caller (experiment runner, vehicle process) moves the vehicle and carries the
requests. Randomness: the planner and the selector draw from separate
generators seeded from ``config.seed``, so for a given seed every selector
sees the same planner random stream (common random numbers).

Invariants: an image is in at most one of {unlabelled, pending, labelled};
at most ``max_pending_queries`` requests are outstanding; a label for an
unknown or already labelled image changes nothing (it is counted). A request
the link gave up on (``StepInput.released``) or that went unanswered for
``request_timeout_s`` frees its slot and its image becomes a candidate again;
a label that still arrives later is applied all the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from corobot.vehicle.exploration import optimistic_reward
from corobot.vehicle.observation import ObservationModel
from corobot.vehicle.planner import Planner, PlannerConfig, TrajectorySet
from corobot.vehicle.reward import RewardModel, augment, sigmoid
from corobot.vehicle.selectors import QueryContext, make_selector, query


@dataclass(frozen=True, slots=True, kw_only=True)
class ExecutiveConfig:
    selector: str = "regret"
    # the logistic regression's inverse L2 penalty: the paper's 1 (docs/results.md, "How hard the reward model
    # may fit": the vehicle that sees for itself flies 10, vehicle/node.py)
    reward_C: float = 1.0
    reward_solver: str = "newton"  # "newton" (own exact fit, warm-started) or "sklearn" (the reference)
    # labels of one class only: "constant" (the paper's: the Laplace estimate everywhere, zero weights) or
    # "penalised" (the intercept penalised as the weights are: dull labels tell topics apart; vehicle/reward.py)
    reward_one_class: str = "constant"
    planner: PlannerConfig = PlannerConfig()
    max_pending_queries: int = 1
    entropy_max_cells: int = 1024  # infogain sums map entropy over a regular subgrid this size at most
    request_timeout_s: float | None = None  # give up on a request unanswered this long (same unit as now_s)
    # a selection chooses among the most recent this many unlabelled images: its time (regret: a batched
    # refit per candidate) stays bounded on a long mission; a 300-step study never has more
    max_candidates: int = 500
    seed: int = 0

    def validate(self) -> None:
        from corobot.shared.config import positive
        from corobot.shared.errors import ConfigError

        try:
            make_selector(self.selector)
        except ValueError as exc:
            raise ConfigError("selector", str(exc)) from None
        positive("reward_C", self.reward_C)
        if not math.isfinite(self.reward_C):  # C = inf is no penalty: separable labels have no optimum
            raise ConfigError("reward_C", f"must be finite, got {self.reward_C!r}")
        if self.reward_solver not in RewardModel.SOLVERS:
            raise ConfigError(
                "reward_solver", f"unknown solver {self.reward_solver!r} (known: {', '.join(RewardModel.SOLVERS)})"
            )
        if self.reward_one_class not in RewardModel.ONE_CLASS:
            raise ConfigError(
                "reward_one_class",
                f"unknown rule {self.reward_one_class!r} (known: {', '.join(RewardModel.ONE_CLASS)})",
            )
        positive("max_pending_queries", self.max_pending_queries)
        positive("entropy_max_cells", self.entropy_max_cells)
        positive("max_candidates", self.max_candidates)
        self.planner.validate()


@dataclass(frozen=True, slots=True, kw_only=True)
class ImageObservation:
    image_id: int
    stamp_s: float
    cell: tuple[int, int]
    image: np.ndarray | None = None  # RGB tile; the oracle observation model ignores it


@dataclass(frozen=True, slots=True, kw_only=True)
class LabelEvent:
    image_id: int
    interesting: bool
    stamp_s: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class QueryRequest:
    image_id: int
    stamp_s: float
    cell: tuple[int, int]
    z: np.ndarray  # (d,)
    selector: str
    utility: float  # the score it ranked by
    n_candidates: int  # how many unlabelled images it was chosen from


@dataclass(frozen=True, slots=True, kw_only=True)
class StepInput:
    now_s: float
    position: tuple[float, float]  # (x, y) in cells
    heading_rad: float
    observation: ImageObservation | None = None
    labels: tuple[LabelEvent, ...] = ()
    released: tuple[int, ...] = ()  # requests the link gave up on: back to the candidates
    query_slot_open: bool = True  # False while the link cannot take a request


@dataclass(frozen=True, slots=True, kw_only=True)
class StepOutput:
    waypoints: np.ndarray  # (L, 2) cells, the best trajectory from here
    headings: np.ndarray  # (L,) rad
    query: QueryRequest | None
    planned_reward: float  # predicted reward of the best trajectory
    n_candidates: int


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class StepPlan:
    """What :meth:`Executive.plan_step` decided: this step's candidate trajectories and the best one."""

    trajectories: TrajectorySet
    scores: np.ndarray  # (K,) predicted reward of each trajectory
    best: int


@dataclass
class ExecutiveStats:
    images: int = 0
    labels_applied: int = 0
    labels_ignored: int = 0
    queries: int = 0
    refits: int = 0
    requests_timed_out: int = 0


class Executive:
    def __init__(self, config: ExecutiveConfig, observation_model: ObservationModel) -> None:
        config.validate()
        self.config = config
        self.observation_model = observation_model
        self.planner = Planner(config.planner)
        # exploration needs a belief with a spread: a learned model's spatial model (the oracle knows the map)
        self._spatial = getattr(observation_model, "spatial", None) if config.planner.explore_sd > 0 else None
        self.selector = make_selector(config.selector)
        self._plan_rng = np.random.default_rng([config.seed, 1])
        self._select_rng = np.random.default_rng([config.seed, 2])
        nx, ny = observation_model.shape
        self.shape = (nx, ny)
        self.visited = np.zeros(nx * ny, dtype=bool)
        self.images: dict[int, tuple[np.ndarray, tuple[int, int]]] = {}
        self._flat_cell: dict[int, int] = {}  # image id -> flat index of its cell (current_z runs every refit)
        self.unlabelled: dict[int, None] = {}  # insertion-ordered set, oldest first
        self.pending: dict[int, float] = {}  # image id -> request time
        self.labels: dict[int, bool] = {}
        self.stats = ExecutiveStats()
        self.model = RewardModel.unfitted(
            observation_model.n_topics, C=config.reward_C, one_class=config.reward_one_class
        )
        self._map_version: int | None = None  # the observation model's version _reward_map is valid for
        self._reward_map: np.ndarray | None = None
        self._map_x: tuple[int, np.ndarray] | None = None  # (version, predict_map() with the intercept column)
        self._logits: np.ndarray | None = None  # (N,) w . x of every cell under the current model
        self._pending: np.ndarray | None = None  # (N,) bool, cells of _reward_map whose sigmoid is not evaluated yet
        self._fit_z: np.ndarray | None = None  # the training z of the current fit
        self._fit_version: int | None = None
        stride = max(1, math.ceil(math.sqrt(nx * ny / config.entropy_max_cells)))
        gx, gy = np.meshgrid(np.arange(0, nx, stride), np.arange(0, ny, stride), indexing="ij")
        self.entropy_cells = (gx * ny + gy).reshape(-1)

    # -------------------------------------------------------------- control
    def set_selector(self, name: str) -> None:
        self.selector = make_selector(name)  # raises ValueError naming the known selectors

    @property
    def reward_map(self) -> np.ndarray:
        """(N,) predicted reward of every cell under the current model (cached)."""
        reward = self._current_reward_map()
        if self._pending is not None:
            self._fill(np.flatnonzero(self._pending))
            self._pending = None  # whole: callers may keep it
        return reward

    def _reward_at(self, cells: np.ndarray) -> np.ndarray:
        """:attr:`reward_map`, valid at least at ``cells``: after a refit the sigmoid is evaluated only
        where the planner looks (most cells are never looked at before the next refit)."""
        reward = self._current_reward_map()
        if self._pending is not None:
            need = cells.reshape(-1)
            self._fill(need[self._pending[need]])
        return reward

    def _optimistic_at(self, cells: np.ndarray) -> np.ndarray:
        """(N,) the exploring score of each cell (:mod:`vehicle.exploration`), valid at ``cells`` only."""
        assert self._spatial is not None, "plan_step explores only with a spatial model"
        unique = np.unique(cells)
        value = np.zeros(self.shape[0] * self.shape[1])
        value[unique] = optimistic_reward(
            self.observation_model.predict_map()[unique],
            self._spatial.concentration(unique),
            self.model.weights_[None, :],
            self.config.planner.explore_sd,
        )[0]
        return value

    def _fill(self, cells: np.ndarray) -> None:
        assert self._reward_map is not None and self._logits is not None and self._pending is not None, (
            "only cells of a built reward map are pending"
        )
        self._reward_map[cells] = sigmoid(self._logits[cells])  # elementwise: the bits of the whole map's sigmoid
        self._pending[cells] = False

    def _design_map(self, build: bool) -> np.ndarray | None:
        """``augment(predict_map())``, the reward model's inputs over the map; once built (``build``), kept up
        to date cell by cell from the observation model's changed cells, which it reads every version."""
        obs = self.observation_model
        if self._map_x is not None and self._map_x[0] != obs.version:
            changed = obs.changed_cells(self._map_x[0])
            if changed is None:
                self._map_x = None
            else:
                self._map_x[1][changed, :-1] = obs.predict_map()[changed]  # as augment(map) holds them
                self._map_x = (obs.version, self._map_x[1])
        if self._map_x is None and build:
            self._map_x = (obs.version, augment(obs.predict_map()))
        return None if self._map_x is None else self._map_x[1]

    def _current_reward_map(self) -> np.ndarray:
        obs = self.observation_model
        self._design_map(build=False)
        if self._reward_map is not None and self._map_version != obs.version:
            assert self._map_version is not None, "set whenever the reward map is built"
            changed = obs.changed_cells(self._map_version)
            if changed is None:
                self._reward_map = None
            elif len(changed):  # only the cells the new observation touched
                if self._pending is not None:
                    self._fill(np.flatnonzero(self._pending))
                    self._pending = None
                self._reward_map = self._reward_map.copy()
                self._reward_map[changed] = self.model.predict_proba(obs.predict_map()[changed])
            self._map_version = obs.version
        if self._reward_map is None:
            self._map_version = obs.version
            x = self._design_map(build=True)
            self._logits = x @ self.model.weights_  # as model.predict_proba(map) computes them
            self._reward_map = np.empty_like(self._logits)
            self._pending = np.ones(len(self._logits), dtype=bool)  # sigmoid not evaluated yet
        return self._reward_map

    def current_z(self, image_ids) -> np.ndarray:
        """(m, d) the observation model's present belief of each image's z (its cell's)."""
        flat = [self._flat_cell[i] for i in image_ids]
        return self.observation_model.predict_map()[flat].reshape(len(flat), -1)

    def restore(self, observations, labels, pending: dict[int, float]) -> None:
        """Rebuild state after a restart: replay observations (in order) and labels, mark requests pending.

        observations : iterable of :class:`ImageObservation`; labels : iterable of :class:`LabelEvent`;
        pending : image id -> request time, for requests sent but not yet answered.
        """
        for obs in observations:
            self._observe(obs)
        for image_id, t in pending.items():
            if image_id in self.unlabelled:
                del self.unlabelled[image_id]
                self.pending[image_id] = t
        if self._apply_labels(labels):
            self._refit()

    # ----------------------------------------------------------------- step
    def step(self, inp: StepInput) -> StepOutput:
        return self.finish_step(inp, self.plan_step(inp))

    def plan_step(self, inp: StepInput) -> StepPlan:
        """Steps 1-3 of the loop (observe, learn, plan); :meth:`finish_step` must follow with the same input."""
        if inp.observation is not None:
            self._observe(inp.observation)
        self._release(inp.released)
        if self.config.request_timeout_s is not None:
            late = [i for i, t in self.pending.items() if inp.now_s - t >= self.config.request_timeout_s]
            self._release(late)
            self.stats.requests_timed_out += len(late)
        if self._apply_labels(inp.labels) or self._training_z_moved():
            self._refit()
        trajectories = self.planner.sample(inp.position, inp.heading_rad, self.shape, self.visited, self._plan_rng)
        if self._spatial is None:
            scores = trajectories.scores(self._reward_at(trajectories.cells))
        else:
            scores = trajectories.scores(self._optimistic_at(trajectories.cells))
        return StepPlan(trajectories=trajectories, scores=scores, best=int(np.argmax(scores)))

    def selection_candidates(self, inp: StepInput) -> int:
        """How many images this step's selection chooses among (after :meth:`plan_step`); 0: no selection
        (slot closed, nothing unlabelled, or every request slot pending)."""
        if inp.query_slot_open and len(self.pending) < self.config.max_pending_queries:
            return min(len(self.unlabelled), self.config.max_candidates)
        return 0

    def finish_step(self, inp: StepInput, plan: StepPlan) -> StepOutput:
        """Step 4 of the loop (ask) after :meth:`plan_step`, and the step's output."""
        best = plan.best
        request = None
        if self.selection_candidates(inp):
            request = self._select(inp.now_s, plan.trajectories, best)
        return StepOutput(
            waypoints=plan.trajectories.positions[best],
            headings=plan.trajectories.headings[best],
            query=request,
            planned_reward=float(plan.scores[best]),
            n_candidates=len(self.unlabelled),
        )

    def _observe(self, obs: ImageObservation) -> None:
        ix, iy = obs.cell
        nx, ny = self.shape
        if not (0 <= ix < nx and 0 <= iy < ny):
            raise ValueError(f"observation cell {obs.cell} is outside the {nx}x{ny} map")
        if obs.image_id in self.images:
            return  # a repeat delivery of the same image
        z = np.asarray(self.observation_model.observe(obs.cell, obs.image), dtype=float)
        self.images[obs.image_id] = (z, (ix, iy))
        self._flat_cell[obs.image_id] = ix * ny + iy
        self.visited[ix * ny + iy] = True
        self.unlabelled[obs.image_id] = None
        self.stats.images += 1

    def _release(self, image_ids) -> None:
        for image_id in image_ids:
            if self.pending.pop(image_id, None) is not None and image_id not in self.labels:
                self.unlabelled[image_id] = None

    def _apply_labels(self, labels) -> bool:
        changed = False
        for label in labels:
            if label.image_id not in self.images or label.image_id in self.labels:
                self.stats.labels_ignored += 1
                continue
            self.labels[label.image_id] = bool(label.interesting)
            self.unlabelled.pop(label.image_id, None)
            self.pending.pop(label.image_id, None)
            self.stats.labels_applied += 1
            changed = True
        return changed

    def _training_z_moved(self) -> bool:
        """A learned model revised the z of a labelled image: the reward model must follow."""
        return (
            self._fit_z is not None
            and self._fit_version != self.observation_model.version
            and not np.array_equal(self._fit_z, self.current_z(list(self.labels)))
        )

    def _refit(self) -> None:
        ids = list(self.labels)
        z = self.current_z(ids)
        y = np.array([self.labels[i] for i in ids], dtype=float)
        previous = self.model.weights_  # warm start: one more label moves the optimum only a little
        self.model = RewardModel(
            C=self.config.reward_C, solver=self.config.reward_solver, one_class=self.config.reward_one_class
        ).fit(z, y, initial_weights=previous)
        self._fit_z, self._fit_version = z, self.observation_model.version
        self._reward_map = None
        self.stats.refits += 1

    def _select(self, now_s: float, trajectories, best: int) -> QueryRequest:
        ids = list(self.unlabelled)[-self.config.max_candidates :]  # the most recent (a released one re-joined last)
        candidate_z = self.current_z(ids)
        context = QueryContext(
            candidate_z=candidate_z,
            model=self.model,
            map_z=self.observation_model.predict_map(),
            trajectories=trajectories,
            best=best,
            entropy_cells=self.entropy_cells,
            concentration=None if self._spatial is None else self._spatial.concentration(),
            explore_sd=0.0 if self._spatial is None else self.config.planner.explore_sd,
        )
        index, utilities = query(self.selector, context, self._select_rng, return_utilities=True)
        image_id = ids[index]
        del self.unlabelled[image_id]
        self.pending[image_id] = now_s
        self.stats.queries += 1
        z, cell = candidate_z[index], self.images[image_id][1]
        return QueryRequest(
            image_id=image_id,
            stamp_s=now_s,
            cell=cell,
            z=z,
            selector=self.selector.name,
            utility=float(utilities[index]),
            n_candidates=len(ids),
        )
