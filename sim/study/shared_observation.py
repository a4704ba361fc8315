"""One observation model for forked rollouts while they fly the same path (exact copy-on-diverge).

Theory of operation: after :func:`sim.study.rollout.run_missions` forks its selectors, their rollouts
usually fly the same cells for many more steps -- a different query changes the path only once its label
has come back and moved the reward model enough to change the planner's best trajectory (in learned mode,
calibrated regime, periods 5 and 20: tens to hundreds of steps of 300). An observation model's state is a
function of the images it has been given, in order (:mod:`vehicle.observation`: perception and the spatial
model are deterministic given the image sequence and the seed, which every selector's rollout shares), so
while the paths agree every rollout would compute the same model, step for step -- the learned model's
perception is most of a learned step's time.

So the forked rollouts run in lockstep (one step each, in turn) and share one model through a
:class:`SharedObservation`: each rollout's executive holds an :class:`ObservationView` of it. The first view
to observe a step's image runs the model; the others, in the same step at the same cell with the same image,
get that step's z back without running it (and then read the same model state the first one planned with).
Before a step, :func:`split_by_cell` moves every rollout whose next cell differs from its group's onto a deep
copy of the model as it stands (after the previous step, before this one): from then on it is that rollout's
own. The results equal separate rollouts' bit for bit; only the CPU time of a shared step's model update is
charged to the rollout that ran it.

A view refuses an observation out of lockstep (a view two steps behind, or the same step at another cell or
with another image) with ``RuntimeError``: that would be a bug in the driver, never a silent difference.
"""

from __future__ import annotations

import copy
from collections import deque

import numpy as np


class SharedObservation:
    """The one model behind some views, and the last step it ran: (cell, image, z)."""

    def __init__(self, model, n_observed: int) -> None:
        self.model = model
        self.n_observed = n_observed  # observations the model has taken
        self.last: tuple | None = None  # (cell, image, z) of the latest one


class ObservationView:
    """An executive's observation model: ``observe`` runs the shared model once per step, everything else is
    the shared model's (``predict_map``, ``version``, ``changed_cells``, ``spatial``, ...)."""

    def __init__(self, shared: SharedObservation) -> None:
        self._shared = shared
        self._n = shared.n_observed  # observations this rollout has made

    @property
    def shared(self) -> SharedObservation:
        return self._shared

    def observe(self, cell, image):
        s = self._shared
        if self._n == s.n_observed:
            z = s.model.observe(cell, image)
            s.n_observed += 1
            s.last = (tuple(cell), image, z)
        elif (
            self._n == s.n_observed - 1
            and s.last is not None
            and s.last[0] == tuple(cell)
            and (s.last[1] is image or np.array_equal(s.last[1], image))
        ):
            z = s.last[2]
        else:
            raise RuntimeError(f"observation at {cell} out of lockstep with the shared model")
        self._n += 1
        return z

    def detach(self) -> None:
        """Go on with a deep copy of the model as it is now (this rollout's path leaves the group's)."""
        s = self._shared
        if self._n != s.n_observed:
            raise RuntimeError("detach between steps only")
        self._shared = SharedObservation(copy.deepcopy(s.model, _kept(s.model)), self._n)

    def __getattr__(self, name: str):
        if name == "_shared":  # not yet set (copying): no recursion
            raise AttributeError(name)
        return getattr(self._shared.model, name)


def _kept(model) -> dict[int, object]:
    """A deepcopy memo of what a copy of ``model`` may share with it: a learned model's remembered images and
    their descriptors, arrays it only ever appends or replaces, never writes into (vehicle.perception), so
    a copy need not hold its own 5 MB of them after 300 steps."""
    perception = getattr(model, "perception", None)
    held = [getattr(perception, name, None) for name in ("_images", "_features")]
    kept = [h for h in held if isinstance(h, deque)]
    if len(kept) != len(held):  # not the memory layout this relies on: copy it all
        return {}
    return {id(a): a for h in kept for a in h}  # the memo's values keep them alive while it copies


def split_by_cell(runs) -> None:
    """Before a lockstep step: in every group of runs sharing a model, the runs whose next cell is not the
    first run's go onto copies of it (one copy per distinct cell; with a moving camera, per distinct cell and
    heading: ``MissionRun.next_view``). ``runs``: :class:`sim.study.rollout.MissionRun`
    objects whose executives hold :class:`ObservationView` models."""
    groups: dict[int, list] = {}
    for run in runs:
        groups.setdefault(id(run.executive.observation_model.shared), []).append(run)
    for group in groups.values():
        by_cell: dict[tuple, list] = {}
        for run in group:
            by_cell.setdefault(run.next_view(), []).append(run)  # the cell (and heading, if the camera moves)
        for runs_here in list(by_cell.values())[1:]:  # the first cell's runs keep the model
            lead = runs_here[0].executive
            lead.observation_model.detach()
            for run in runs_here[1:]:
                run.executive.observation_model._shared = lead.observation_model.shared
            for run in runs_here:
                exe = run.executive
                if exe._spatial is not None:  # the exploring planner holds the model's spatial model
                    exe._spatial = exe.observation_model.spatial
