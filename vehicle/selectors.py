"""Query selectors: which observed, unlabelled image to send for labelling next.

Theory of operation: a selector ranks the candidate images of a
:class:`QueryContext` by a utility and returns the best one's index (and, on
request, every utility, so the operator can be told why an image was sent).
scikit-activeml manners: ``__init__`` stores parameters only, randomness comes
in through the ``rng`` argument, selectors keep no state between calls.

* ``random``   -- uniform over the candidates.
* ``uniform``  -- the latest observation (with one request slot that opens
  every labelling period, that is every n-th image).
* ``entropy``  -- uncertainty sampling: binary entropy of g(z).
* ``infogain`` -- eq. 5: entropy of the predicted reward map minus its
  expected entropy after adding the label (expectation over y ~ g(z)).
* ``regret``   -- Algorithms 3-4: for each candidate and each label y, refit
  with the temporary label, find the best of *the same* candidate
  trajectories under the temporary model, and measure how much more reward it
  plans than the trajectory chosen now (both scored by the temporary model);
  utility = expected value over y ~ g(z). When the planner explores
  (``explore_sd`` > 0) trajectories are scored, under each temporary model,
  by the same upper confidence bound the planner maximises
  (:func:`vehicle.exploration.optimistic_reward`).

Temporary refits of every candidate and label run in one batch
(:meth:`vehicle.reward.RewardModel.refit_with`). Their predictions over the
map -- the selectors' hot spot, two per candidate over up to a thousand cells --
use an exponential-based sigmoid (:func:`vehicle.reward.expit_`) and the entropy
straight from the logits (:func:`vehicle.reward.entropy_sums`), equal to the
plain sigmoid and entropy to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from corobot.shared.messages import KNOWN_SELECTORS
from corobot.vehicle.exploration import optimistic_reward
from corobot.vehicle.planner import TrajectorySet
from corobot.vehicle.reward import RewardModel, augment, binary_entropy, entropy_sums, expit_


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class QueryContext:
    """What a selector may look at.

    candidate_z   : (m, d) topic vectors of the unlabelled images, oldest first.
    model         : the current fitted reward model.
    map_z         : (N, d) predicted topic vectors of every cell (flat index).
    trajectories  : this step's candidate trajectories (regret).
    best          : index of the trajectory the robot follows now.
    entropy_cells : flat indices of the cells the map entropy is summed over
                    (infogain); None means every cell.
    concentration : (N,) the spatial belief's concentration per cell (inf where observed), with
                    ``explore_sd`` > 0: the planner's exploring score (regret scores the same).
    """

    candidate_z: np.ndarray
    model: RewardModel
    map_z: np.ndarray | None = None
    trajectories: TrajectorySet | None = None
    best: int = 0
    entropy_cells: np.ndarray | None = None
    concentration: np.ndarray | None = None
    explore_sd: float = 0.0


class Selector(Protocol):
    name: str
    uses_rng: bool  # draws from the rng it is given (even with one candidate); the others never touch it

    def utilities(self, context: QueryContext, rng: np.random.Generator) -> np.ndarray:
        """(m,) utility per candidate; the query is the argmax."""


def query(selector: Selector, context: QueryContext, rng: np.random.Generator, return_utilities: bool = False):
    """Index of the candidate to send (first among ties), optionally with the (m,) utilities."""
    if len(context.candidate_z) == 0:
        raise ValueError("no unlabelled candidates to choose from")
    u = selector.utilities(context, rng)
    index = int(np.argmax(u))
    return (index, u) if return_utilities else index


class RandomSelector:
    name = "random"
    uses_rng = True

    def utilities(self, context, rng):
        return rng.random(len(context.candidate_z))


class UniformSelector:
    name = "uniform"
    uses_rng = False

    def utilities(self, context, rng):
        return np.arange(len(context.candidate_z), dtype=float)  # recency: latest wins


class EntropySelector:
    name = "entropy"
    uses_rng = False

    def utilities(self, context, rng):
        return binary_entropy(context.model.predict_proba(context.candidate_z))


def _temporary_models(context: QueryContext) -> tuple[np.ndarray, np.ndarray]:
    """Weights (2m, d+1) for labels y=0 (first m) and y=1 (last m), and P(y=1) (m,)."""
    z = context.candidate_z
    m = len(z)
    W = context.model.refit_with(np.vstack([z, z]), np.r_[np.zeros(m), np.ones(m)])
    return W, context.model.predict_proba(z)


def _expect(values: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """values (2m,) for y=0 then y=1 -> (m,) expectation under P(y=1) = p1."""
    m = len(p1)
    return (1 - p1) * values[:m] + p1 * values[m:]


class InformationGainSelector:
    name = "infogain"
    uses_rng = False

    def utilities(self, context, rng):
        if context.map_z is None:
            raise ValueError("infogain needs map_z in the context")
        z_eval = context.map_z if context.entropy_cells is None else context.map_z[context.entropy_cells]
        W, p1 = _temporary_models(context)
        h_now = binary_entropy(context.model.predict_proba(z_eval)).sum()
        h_after = entropy_sums(augment(z_eval), W)  # (2m,) summed map entropy under each temporary model
        return h_now - _expect(h_after, p1)


class RegretSelector:
    name = "regret"
    uses_rng = False

    def utilities(self, context, rng):
        traj = context.trajectories
        if traj is None or context.map_z is None:
            raise ValueError("regret needs the candidate trajectories and map_z in the context")
        cells, M = traj.incidence()  # trajectory scores = M @ reward[cells]
        W, p1 = _temporary_models(context)
        if context.explore_sd > 0 and context.concentration is not None:  # the planner's exploring score
            scores = (
                optimistic_reward(context.map_z[cells], context.concentration[cells], W, context.explore_sd) @ M.T
            )  # (2m, K)
        else:
            scores = expit_(augment(context.map_z[cells]) @ W.T).T @ M.T  # (2m, K)
        regret = scores.max(1) - scores[:, context.best]
        return _expect(regret, p1)


SELECTORS: dict[str, type] = {
    name: {
        cls.name: cls
        for cls in (  # named and ordered by the one shared list
            RandomSelector,
            UniformSelector,
            EntropySelector,
            InformationGainSelector,
            RegretSelector,
        )
    }[name]
    for name in KNOWN_SELECTORS
}


def make_selector(name: str) -> Selector:
    try:
        return SELECTORS[name]()
    except KeyError:
        raise ValueError(f"unknown selector {name!r} (known: {', '.join(SELECTORS)})") from None
