"""One mission in one process, under simulated time (the paper's experiment loop).

Theory of operation: a discrete-event loop of ``n_steps`` steps, one cell per
step. Each step the vehicle's camera observes the cell it is on; labels whose
delivery time has come are handed to the executive with that observation; the
executive plans and maybe emits a label request; the request goes into a
*label channel* that decides when (and whether) the label comes back; the
in-process vehicle stand-in moves one cell along the plan.

Label channels: :class:`FixedPeriodChannel` is the paper's bandwidth model
(a label arrives a fixed labelling period after its request, one request at a
time); :class:`sim.study.link_channel.LinkChannel` takes the delay from the real
link code at a device preset. A channel has ``send(request, now)`` and
``poll(now) -> (labels, released)``. Its operator (``MissionConfig.operator``,
:mod:`sim.study.operator`) is by default the oracle: the label is the true
interest map R(x) at the image's cell; ``image`` labels from the thumbnail the
vehicle would send, judged by the station's image judge (an ``operator=``
object the caller builds, since it needs the world's interest profile).

Shared prefix (:func:`run_missions`): rollouts that differ only in the
selector, under the fixed-period channel, are identical step for step until
the first selection among two or more candidates -- a selection among one
picks it whatever the selector, the random selector is the only one that
draws from the executive's selector rng, and the channel reads only a
request's image id and cell (so this holds for any ``max_pending_queries``;
not for the link channel, whose messages carry the selector's name and
utility). That prefix runs once (under "random" when it is among them, so
its rng stream is its own) and is forked there: the loop state
(:class:`MissionRun`) is deep-copied, each copy takes its selector and runs
to the end. The forks then run in lockstep, one step each in turn, sharing
one observation model for as long as they fly the same cells (a rollout whose
next cell differs goes on with a copy: :mod:`sim.study.shared_observation`),
so a learned model's perception runs once per step of each distinct path.
Results equal separate :func:`run_mission` calls field for
field, but for the utilities of the queries sent during the prefix (NaN but
in the prefix selector's own result), ``seconds``, ``cpu_seconds`` and
``shared_steps``.

Metrics: *reward rate* = unique interesting cells observed / steps;
*map cross-entropy* = mean over all cells of the binary cross-entropy between
the interest map R(x) and the final predicted reward g(Z(x)).
"""

from __future__ import annotations

import copy
import dataclasses
import heapq
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Mapping

import numpy as np

from corobot.sim.study.grid_vehicle import GridVehicle
from corobot.sim.study.shared_observation import ObservationView, SharedObservation, split_by_cell
from corobot.vehicle.executive import (
    Executive,
    ExecutiveConfig,
    ImageObservation,
    LabelEvent,
    QueryRequest,
    StepInput,
    StepPlan,
)
from corobot.vehicle.observation import STUDY_OBSERVATION_MODES, make_observation_model
from corobot.vehicle.perception import PerceptionConfig
from corobot.vehicle.selectors import make_selector
from corobot.vehicle.spatial import SpatialConfig

if TYPE_CHECKING:
    from corobot.sim.world.camera_config import CameraConfig

OBSERVATION_MODES = STUDY_OBSERVATION_MODES  # re-exported: the study validates its modes against it


class FixedPeriodChannel:
    """A label arrives exactly ``period_steps`` after its request; nothing is ever lost.

    ``operator``: None (the oracle: R(x) at the cell) or an object with ``label(cell) -> bool``
    (:class:`sim.study.operator.ImageJudgeOperator`).
    """

    def __init__(self, period_steps: float, interest: np.ndarray, operator=None) -> None:
        self.period_steps = period_steps
        self.interest = interest
        self.operator = operator
        self._due: list[tuple[float, int, bool]] = []

    def send(self, request: QueryRequest, now: float) -> None:
        qx, qy = request.cell
        interesting = bool(self.interest[qx, qy]) if self.operator is None else self.operator.label((qx, qy))
        heapq.heappush(self._due, (now + self.period_steps, request.image_id, interesting))

    def poll(self, now: float) -> tuple[tuple[LabelEvent, ...], tuple[int, ...]]:
        out = []
        while self._due and self._due[0][0] <= now:
            t, image_id, interesting = heapq.heappop(self._due)
            out.append(LabelEvent(image_id=image_id, interesting=interesting, stamp_s=t))
        return tuple(out), ()


def labels_arriving(period_steps: float, n_steps: int) -> int:
    """How many labels reach the vehicle in an ``n_steps`` mission under :class:`FixedPeriodChannel` with one
    request at a time: the first request goes out at step 0 and each label is polled at the first whole step
    at or after it is due, the next request going out that step, so label k arrives at step k * ceil(period)
    and counts while that step is < n_steps."""
    return (int(n_steps) - 1) // max(1, math.ceil(period_steps))


def longest_labelled_period(periods, n_steps: int, min_labels: int = 2) -> float | None:
    """The longest of ``periods`` at which at least ``min_labels`` labels arrive (None: at none of them).

    Where fewer arrive, the selector's choices cannot reach the reward model (at most one label: every
    selector sends the same first image), so a claim about low bandwidth is tested here instead.
    """
    ok = [float(p) for p in periods if labels_arriving(float(p), n_steps) >= min_labels]
    return max(ok) if ok else None


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionConfig:
    n_steps: int = 300
    labelling: str = "period"  # "period": fixed labelling period; "link": delays from the link model
    labelling_period_steps: float = 10.0
    link_preset: str = "whoi-fsk0"  # with labelling = "link" (see link/presets.py)
    step_s: float = 1.0  # mission seconds per one-cell step (converts link time to steps)
    thumbnail_bytes: int = 300  # byte budget of each label request's thumbnail
    # who answers (sim.study.operator): "oracle" (R(x), the paper's) or "image" (the station's image judge on
    # the thumbnail the vehicle would send; the caller passes the operator object, see run_mission)
    operator: str = "oracle"
    # link mode: give up on a request unanswered this long (None: 3x the preset's idle round trip)
    request_timeout_steps: float | None = None
    executive: ExecutiveConfig = ExecutiveConfig()
    # what the vehicle sees with: "oracle" (the paper's: true z, Z(x) known), "seen" (true z at visited
    # cells only, the learned modes' spatial model elsewhere), "learned" (camera images only),
    # "learned+prior" (images and a coarse prior survey, prior_factor cells a block)
    observation: str = "oracle"
    # numba's kernels: the same bits as the vehicle's numpy path, 2-3x faster over a study's rollouts
    perception: PerceptionConfig = PerceptionConfig(implementation="compiled")
    spatial: SpatialConfig = SpatialConfig()
    prior_factor: int = 10
    # how the camera renders the images learned modes (and link-mode thumbnails) see; None: the default
    # procedural camera (sim.world.camera_config.PRESETS names others)
    camera: CameraConfig | None = None
    # the camera moves as the rehearsal's does: each image at the vehicle's heading and smeared over this
    # speed's motion during the exposure (sim.world.camera); None: at heading 0 and still (the paper protocol)
    camera_speed_mps: float | None = None

    def validate(self) -> None:
        from corobot.shared.config import positive
        from corobot.shared.errors import ConfigError

        positive("n_steps", self.n_steps)
        if self.labelling not in ("period", "link"):
            raise ConfigError("labelling", f"must be 'period' or 'link', got {self.labelling!r}")
        positive("labelling_period_steps", self.labelling_period_steps)
        positive("step_s", self.step_s)
        positive("thumbnail_bytes", self.thumbnail_bytes)
        from corobot.sim.study.operator import STUDY_OPERATORS

        if self.operator not in STUDY_OPERATORS:
            raise ConfigError("operator", f"unknown operator {self.operator!r} (known: {', '.join(STUDY_OPERATORS)})")
        if self.labelling == "link":
            from corobot.link.presets import PRESETS

            if self.link_preset not in PRESETS:
                raise ConfigError("link_preset", f"unknown preset {self.link_preset!r} (known: {', '.join(PRESETS)})")
        if self.observation not in OBSERVATION_MODES:
            raise ConfigError(
                "observation", f"unknown mode {self.observation!r} (known: {', '.join(OBSERVATION_MODES)})"
            )
        positive("prior_factor", self.prior_factor)
        self.perception.validate()
        self.spatial.validate()
        if self.camera is not None:
            self.camera.validate()
        if self.camera_speed_mps is not None and not (0 <= self.camera_speed_mps < math.inf):
            raise ConfigError("camera_speed_mps", f"must be a finite number >= 0, got {self.camera_speed_mps}")
        self.executive.validate()


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class MissionResult:
    reward_rate: float  # unique interesting cells observed per step
    interesting_visited: int
    cross_entropy: float  # nats per cell
    n_queries: int
    n_labels: int
    path: np.ndarray  # (n_steps, 2) int cells observed, in order
    # (step, image id, utility); run_missions: NaN utility for a query of the shared prefix that another
    # selector's rollout sent (this selector's utility for it was never computed)
    queries: list[tuple[int, int, float]] = field(default_factory=list)
    reward_map: np.ndarray | None = None  # (nx, ny) final predicted reward
    # learned modes: adjusted mutual information between the learned and the true dominant topic,
    # over the visited cells and over the whole map (the spatial model's prediction); None for oracle
    ami_visited: float | None = None
    ami_map: float | None = None
    seconds: float = 0.0  # wall time of this rollout (run_missions: the shared prefix plus its own part)
    # CPU time (process time) of this rollout; run_missions: its own part plus an equal share of the shared
    # prefix, so the selectors' cpu_seconds add up to what the point cost (the benchmark's figure)
    cpu_seconds: float = 0.0
    shared_steps: int = 0  # run_missions: leading steps run once for every selector (n_steps: never forked)
    n_labels_true: int = 0  # labels that agree with R(x) at their image's cell (the oracle's: all of them)
    n_labels_false_yes: int = 0  # labels "interesting" where R(x) says not (false positives)


def map_cross_entropy(interest: np.ndarray, predicted: np.ndarray, eps: float = 1e-9) -> float:
    """Mean binary cross-entropy (nats) between a 0/1 map and predicted probabilities."""
    p = np.clip(predicted.reshape(-1), eps, 1 - eps)
    r = interest.reshape(-1).astype(float)
    return float(-(r * np.log(p) + (1 - r) * np.log1p(-p)).mean())


def initial_heading(trial_seed: int) -> float:
    return float(np.random.default_rng([trial_seed, 0]).uniform(0, 2 * math.pi))


def run_mission(
    topic_z: np.ndarray,
    interest: np.ndarray,
    config: MissionConfig,
    *,
    trial_seed: int,
    channel=None,
    camera=None,
    start_heading_rad: float | None = None,
    executive_seed: int | None = None,
    operator=None,
) -> MissionResult:
    """Run one mission from the map centre; see the module docstring.

    topic_z  : (nx, ny, d) true topic map (the oracle observation model reads it).
    interest : (nx, ny) bool interest map R(x) (the oracle operator reads it).
    trial_seed : seeds the start heading and the executive (planner/selector streams),
        so two selectors run with the same trial seed share their random numbers.
    channel  : a label channel (default: FixedPeriodChannel(config.labelling_period_steps)).
    camera   : optional; if given its tiles are passed to the executive as the images.
    start_heading_rad, executive_seed : override what ``trial_seed`` would choose (to replay
        another run's start, e.g. a rehearsal's).
    operator : with ``config.operator == "image"`` (required then), the study operator the channel asks
        (:func:`sim.study.operator.make_image_operator`); ignored when ``channel`` is given.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    run = MissionRun(
        topic_z,
        interest,
        config,
        trial_seed=trial_seed,
        channel=channel,
        camera=camera,
        start_heading_rad=start_heading_rad,
        executive_seed=executive_seed,
        operator=operator,
    )
    while not run.done:
        run.end_step(*run.begin_step())
    return run.result(seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)


def run_missions(
    topic_z: np.ndarray,
    interest: np.ndarray,
    configs: Mapping[str, MissionConfig],
    *,
    trial_seed: int,
    start_heading_rad: float | None = None,
    executive_seed: int | None = None,
    share_prefix: bool = True,
    camera=None,
    operator=None,
) -> dict[str, MissionResult]:
    """One mission per selector (``configs`` keyed by selector, identical but for ``executive.selector``),
    equal to a :func:`run_mission` call each, sharing their common prefix (module docstring).

    The prefix is shared only under the fixed-period channel ("period" labelling) and when at most one
    selector draws from the selector rng; otherwise (or with ``share_prefix=False``) each runs alone.
    A query sent during the prefix carries the prefix selector's utility in that selector's result and
    NaN in the others'. ``seconds`` of each result: the prefix's wall time plus its own part's;
    ``cpu_seconds``: its own part's CPU time plus an equal share of the prefix's (a step the forks share the
    observation model of is charged to the rollout that ran the model). ``camera``, ``operator``: as
    :func:`run_mission`'s, shared by every rollout (e.g. a :class:`sim.study.tile_cache.TileCache`).
    """
    return run_mission_groups(
        topic_z,
        interest,
        [configs],
        trial_seed=trial_seed,
        start_heading_rad=start_heading_rad,
        executive_seed=executive_seed,
        share_prefix=share_prefix,
        camera=camera,
        operator=operator,
    )[0]


def _share_key(config: MissionConfig) -> MissionConfig:
    """What groups must agree on to share one observation model: all but the selector and the period."""
    return dataclasses.replace(
        config, labelling_period_steps=1.0, executive=dataclasses.replace(config.executive, selector="uniform")
    )


def run_mission_groups(
    topic_z: np.ndarray,
    interest: np.ndarray,
    groups,
    *,
    trial_seed: int,
    start_heading_rad: float | None = None,
    executive_seed: int | None = None,
    share_prefix: bool = True,
    camera=None,
    operator=None,
) -> list[dict[str, MissionResult]]:
    """:func:`run_missions` of each of ``groups`` (a list of its ``configs``), the same results, run in
    lockstep: groups that differ only in the labelling period (and their forks) share one observation model
    while their paths agree (:mod:`sim.study.shared_observation`) -- until a label comes back the period
    changes nothing, and often for long after."""
    kwargs = dict(
        trial_seed=trial_seed,
        start_heading_rad=start_heading_rad,
        executive_seed=executive_seed,
        camera=camera,
        operator=operator,
    )
    out: list[dict[str, MissionResult] | None] = [None] * len(groups)
    lockstep: list[_Group] = []
    models: list[tuple[MissionConfig, SharedObservation]] = []  # (share key, the model its groups start on)
    for i, configs in enumerate(groups):
        names = list(configs)
        if not names:
            out[i] = {}
            continue
        reference = configs[names[0]]
        for name, c in configs.items():
            if c.executive.selector != name:
                raise ValueError(f"configs[{name!r}] runs selector {c.executive.selector!r}")
            if dataclasses.replace(c, executive=dataclasses.replace(c.executive, selector=names[0])) != reference:
                raise ValueError(f"configs[{name!r}] differs from configs[{names[0]!r}] in more than the selector")
        rng_users = [name for name in names if make_selector(name).uses_rng]
        if not share_prefix or len(rng_users) > 1 or reference.labelling != "period":
            out[i] = {name: run_mission(topic_z, interest, c, **kwargs) for name, c in configs.items()}
            continue
        first = (rng_users or names)[0]  # the only selector whose rng stream the prefix must be
        c0 = time.process_time()
        run = MissionRun(topic_z, interest, configs[first], **kwargs)
        key = _share_key(reference)
        found = next((m for m in models if m[0] == key), None)
        if found is None:
            found = (key, SharedObservation(run.executive.observation_model, 0))
            models.append(found)
        shared = found[1]
        run.executive.observation_model = ObservationView(shared)
        if run.executive._spatial is not None:  # the exploring planner reads the model's spatial model
            run.executive._spatial = shared.model.spatial
        lockstep.append(_Group(i, configs, names, first, run, cpu=time.process_time() - c0))
    while any(not g.run.done for g in lockstep):
        c1 = time.process_time()
        split_by_cell([r for g in lockstep for r in g.runs() if not r.done])
        split_cpu = (time.process_time() - c1) / max(1, sum(len(g.names) for g in lockstep))
        for g in lockstep:
            if not g.run.done:
                g.step(split_cpu)
    for g in lockstep:
        out[g.index] = g.results()
    return out  # type: ignore[return-value]


class _Group:
    """One :func:`run_missions` call's state in the lockstep loop: the shared prefix, then the forks."""

    def __init__(self, index, configs, names, first, run, *, cpu: float) -> None:
        self.index, self.configs, self.names, self.first = index, configs, names, first
        self.run = run
        self.prefix_wall, self.prefix_cpu = 0.0, cpu  # its own steps' (the lockstep loop runs others between)
        self.branches: dict[str, MissionRun] | None = None
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    def runs(self):
        return [self.run] if self.branches is None else list(self.branches.values())

    def step(self, split_cpu: float) -> None:
        if self.branches is not None:
            for name, branch in self.branches.items():
                t1, c1 = time.perf_counter(), time.process_time()
                branch.end_step(*branch.begin_step())
                self.wall[name] += time.perf_counter() - t1
                self.cpu[name] += time.process_time() - c1 + split_cpu
            return
        t1, c1 = time.perf_counter(), time.process_time()
        inp, plan = self.run.begin_step()
        if self.run.executive.selection_candidates(inp) < 2:
            self.run.end_step(inp, plan)
            self.prefix_wall += time.perf_counter() - t1
            self.prefix_cpu += time.process_time() - c1 + split_cpu * len(self.names)
            return
        self.prefix_wall += time.perf_counter() - t1
        self.prefix_cpu += time.process_time() - c1 + split_cpu * len(self.names)
        # the selectors may choose differently from here on: fork
        prefix_s, self.shared_steps = self.prefix_wall, self.run.t
        self.wall = dict.fromkeys(self.names, prefix_s)
        self.cpu = dict.fromkeys(self.names, self.prefix_cpu / len(self.names))
        self.branches = {}
        shared = self.run.executive.observation_model.shared  # the model the copies go on sharing (as it is now)
        keep = (shared, shared.model, getattr(shared.model, "spatial", None))
        for name in [n for n in self.names if n != self.first] + [self.first]:  # the original goes last
            t1, c1 = time.perf_counter(), time.process_time()
            if name == self.first:
                branch, b_inp, b_plan = self.run, inp, plan
            else:
                branch, b_inp, b_plan = self.run.copy_mid_step(inp, plan, share=keep)
            branch.fork(name, self.configs[name])
            branch.end_step(b_inp, b_plan)
            self.wall[name] += time.perf_counter() - t1
            self.cpu[name] += time.process_time() - c1
            self.branches[name] = branch

    def results(self) -> dict[str, MissionResult]:
        if self.branches is None:  # never forked: the prefix was the whole mission
            seconds, cpu_share = self.prefix_wall, self.prefix_cpu / len(self.names)
            return {
                name: self.run.result(
                    seconds=seconds, cpu_seconds=cpu_share, shared_steps=self.run.t, own_utilities=name == self.first
                )
                for name in self.names
            }
        return {
            name: self.branches[name].result(
                seconds=self.wall[name], shared_steps=self.shared_steps, cpu_seconds=self.cpu[name]
            )
            for name in self.names
        }


class MissionRun:
    """One mission's loop state (executive, channel, vehicle, camera, path, queries, label count, step),
    all of it in this object so that a run can be deep-copied mid-step and the copies run on apart.

    A step is ``begin_step()`` (the camera image, the labels due, the executive's plan) then
    ``end_step(inp, plan)`` (the selection, the request into the channel, the move).
    """

    def __init__(
        self,
        topic_z: np.ndarray,
        interest: np.ndarray,
        config: MissionConfig,
        *,
        trial_seed: int,
        channel=None,
        camera=None,
        start_heading_rad: float | None = None,
        executive_seed: int | None = None,
        operator=None,
    ) -> None:
        config.validate()
        if config.operator == "oracle":
            operator = None  # the channels' own oracle path: the paper's labels, bit for bit
        elif operator is None and channel is None:
            raise ValueError(
                f"operator {config.operator!r} needs the world's interest profile: pass operator= "
                "(sim.study.operator.make_image_operator)"
            )
        nx, ny = interest.shape
        exe_config = dataclasses.replace(
            config.executive, seed=trial_seed if executive_seed is None else executive_seed
        )
        if config.labelling == "link":
            from corobot.sim.study.link_channel import nominal_period_steps

            timeout = config.request_timeout_steps or 3 * nominal_period_steps(
                config.link_preset, step_s=config.step_s, thumbnail_bytes=config.thumbnail_bytes
            )
            exe_config = dataclasses.replace(exe_config, request_timeout_s=timeout)
        if config.observation not in ("oracle", "seen") or (channel is None and config.labelling == "link"):
            from corobot.sim.world.camera import Camera
            from corobot.sim.world.maps import TopicMap

            camera = camera or Camera(TopicMap(topic_z), seed=trial_seed, config=config.camera)
        if channel is None and config.labelling == "link":
            from corobot.sim.study.link_channel import LinkChannel

            channel = LinkChannel(
                config.link_preset,
                interest=interest,
                camera=camera,
                step_s=config.step_s,
                thumbnail_bytes=config.thumbnail_bytes,
                seed=trial_seed,
                operator=operator,
            )
        heading = initial_heading(trial_seed) if start_heading_rad is None else start_heading_rad
        self.config = config
        self.topic_z, self.interest = topic_z, interest
        self.executive = Executive(exe_config, observation_model(config, topic_z, seed=exe_config.seed))
        self.channel = channel or FixedPeriodChannel(config.labelling_period_steps, interest, operator)
        self.camera = camera
        self.operator = operator
        self.vehicle = GridVehicle(float(nx // 2), float(ny // 2), heading)
        self.path = np.zeros((config.n_steps, 2), dtype=int)
        self.queries: list[tuple[int, int, float]] = []
        self.n_labels = 0
        self.n_labels_true = 0
        self.n_labels_false_yes = 0
        self.t = 0  # the step under way (begun, not yet ended) or next

    def copy_mid_step(self, inp: StepInput, plan: StepPlan, *, share=()) -> tuple[MissionRun, StepInput, StepPlan]:
        """A deep copy of this run and of the step under way. The world maps (inputs, never written) and
        the camera are shared, not copied: a camera's image of a cell is a function of the cell alone
        (its noise is seeded per cell), its state only caches, behind a lock that cannot be copied; so is
        the operator (its answer is a function of the cell, its state a cache). ``share``: more objects
        the copy refers to rather than copies (the caller's business that this is right)."""
        memo = {id(x): x for x in (self.topic_z, self.interest, self.camera, self.operator, *share) if x is not None}
        return copy.deepcopy((self, inp, plan), memo)

    def next_cell(self) -> tuple[int, int]:
        """The cell the next :meth:`begin_step` observes (the vehicle's, rounded)."""
        s = self.vehicle.state()
        return (int(round(s.north_m)), int(round(s.east_m)))

    def next_view(self) -> tuple:
        """What the next image depends on: the next cell, and with a moving camera the heading too
        (:func:`sim.study.shared_observation.split_by_cell` keeps only rollouts that see the same image on one
        model)."""
        if self.config.camera_speed_mps is None:
            return self.next_cell()
        return (self.next_cell(), float(self.vehicle.state().heading_rad))

    @property
    def done(self) -> bool:
        return self.t >= self.config.n_steps

    def begin_step(self) -> tuple[StepInput, StepPlan]:
        t, s = self.t, self.vehicle.state()
        cell = self.next_cell()
        self.path[t] = cell
        speed = self.config.camera_speed_mps
        pose = {} if speed is None else {"heading_rad": s.heading_rad, "speed_mps": speed}  # still: heading 0
        image = self.camera.render(*cell, **pose) if self.camera is not None else None
        labels, released = self.channel.poll(t)
        self.n_labels += len(labels)
        for lab in labels:  # the image id is the step its image was taken at
            qx, qy = self.path[lab.image_id]
            self.n_labels_true += int(lab.interesting == bool(self.interest[qx, qy]))
            self.n_labels_false_yes += int(lab.interesting and not self.interest[qx, qy])
        inp = StepInput(
            now_s=float(t),
            position=(s.north_m, s.east_m),
            heading_rad=s.heading_rad,
            observation=ImageObservation(image_id=t, stamp_s=float(t), cell=cell, image=image),
            labels=labels,
            released=released,
        )
        return inp, self.executive.plan_step(inp)

    def end_step(self, inp: StepInput, plan: StepPlan) -> None:
        t = self.t
        out = self.executive.finish_step(inp, plan)
        if out.query is not None:
            self.channel.send(out.query, float(t))
            self.queries.append((t, out.query.image_id, out.query.utility))
        self.vehicle.goto([(float(n), float(e)) for n, e in out.waypoints[:1]])  # the interface takes pairs
        self.vehicle.step(float(t + 1))
        self.t = t + 1

    def fork(self, selector: str, config: MissionConfig) -> None:
        """Go on as ``selector``'s rollout (``config``: this run's but for the selector); the queries so far
        were chosen by the prefix selector, so their utilities become NaN unless it is this one."""
        if selector != self.executive.selector.name:
            self.executive.set_selector(selector)
            self.queries = [(t, image_id, math.nan) for t, image_id, _ in self.queries]
        self.config = config

    def result(
        self, *, seconds: float = 0.0, cpu_seconds: float = 0.0, shared_steps: int = 0, own_utilities: bool = True
    ) -> MissionResult:
        """The mission's metrics (after the last step); ``own_utilities=False``: every query utility NaN."""
        interest, config = self.interest, self.config
        nx, ny = interest.shape
        path = self.path.copy()
        visited = np.zeros((nx, ny), dtype=bool)
        visited[path[:, 0], path[:, 1]] = True
        hits = int((visited & interest).sum())
        reward_map = self.executive.reward_map.reshape(nx, ny).copy()
        queries = [(t, i, u if own_utilities else math.nan) for t, i, u in self.queries]
        ami = {}
        if config.observation != "oracle":
            ami = topic_recovery(self.topic_z, self.executive.observation_model.predict_map(), visited)
        return MissionResult(
            reward_rate=hits / config.n_steps,
            interesting_visited=hits,
            cross_entropy=map_cross_entropy(interest, reward_map),
            n_queries=len(queries),
            n_labels=self.n_labels,
            path=path,
            queries=queries,
            reward_map=reward_map,
            seconds=seconds,
            cpu_seconds=cpu_seconds,
            shared_steps=shared_steps,
            n_labels_true=self.n_labels_true,
            n_labels_false_yes=self.n_labels_false_yes,
            **ami,
        )


def observation_model(config: MissionConfig, topic_z: np.ndarray, *, seed: int):
    """The executive's observation model for ``config.observation``; the learned ones know no topic map
    (``seen`` reads it at visited cells only),
    ``learned+prior`` gets the coarse survey (``prior_factor`` cells a block) through the vehicle's resampler."""
    shape = topic_z.shape[:2]
    prior = None
    if config.observation == "learned+prior":
        from corobot.sim.world.prior_map import coarse_survey
        from corobot.vehicle.prior import resample_prior

        prior = resample_prior(coarse_survey(topic_z, config.prior_factor), shape)
    return make_observation_model(
        config.observation,
        shape,
        topic_z=topic_z if config.observation in ("oracle", "seen") else None,
        prior_classes=prior,
        perception=dataclasses.replace(config.perception, seed=seed),
        spatial=config.spatial,
    )


def topic_recovery(topic_z: np.ndarray, predicted: np.ndarray, visited: np.ndarray) -> dict[str, float]:
    """AMI between true and learned dominant topics, over the visited cells and the whole map."""
    from sklearn.metrics import adjusted_mutual_info_score

    true = topic_z.reshape(-1, topic_z.shape[-1]).argmax(1)
    learned = predicted.argmax(1)
    v = visited.reshape(-1)
    return dict(
        ami_visited=float(adjusted_mutual_info_score(true[v], learned[v])),
        ami_map=float(adjusted_mutual_info_score(true, learned)),
    )


def lawnmower_reward_rates(interest: np.ndarray, n_steps: int, lane_spacing: int = 5) -> list[float]:
    """Reward rate of each of the 8 lawnmower paths on this interest map."""
    from corobot.vehicle.lawnmower import lawnmower_paths

    rates = []
    for path in lawnmower_paths(interest.shape, n_steps, lane_spacing):
        cells = path[:n_steps]
        visited = np.zeros(interest.shape, dtype=bool)
        visited[cells[:, 0], cells[:, 1]] = True
        rates.append(int((visited & interest).sum()) / n_steps)
    return rates
