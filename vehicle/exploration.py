"""Exploration where the vehicle is ignorant: an upper confidence bound on each cell's reward.

Theory of operation
-------------------
The paper's planner scores a trajectory by the predicted reward g(m(x)) =
sigmoid(w . m(x) + b) of its unvisited cells, m(x) the spatial model's mean
topic vector there. Where the vehicle has seen nothing, m(x) is the prior mean
and g says "as interesting as the average topic": the greedy planner has no
reason to prefer a place whose interest it does not know over a place it knows
to be dull-ish.

The spatial model's belief about z(x) is a Dirichlet with mean m(x) and total
concentration A(x) = prior_strength + evidence(x) (:mod:`vehicle.spatial`);
at an observed cell z is known (A = inf). Under that belief the reward logit
w . z has mean w . m + b and variance (exact for a Dirichlet)

    s^2(x) = (sum_k w_k^2 m_k - (w . m)^2) / (A + 1),

which is large only where two things hold at once: the spatial model does not
know the topic mix (small A), and the reward model tells those topics apart
(w differs across the topics m puts weight on). A flat bonus on the spatial
uncertainty alone lacks the second factor: it pulls the vehicle towards the
unknown even when every topic it could find there is one the operator has
called dull, and away from a known interesting patch by as much as anywhere.

The exploring score of a cell is the reward at the upper confidence bound of
its logit,

    u(x) = sigmoid(w . m(x) + b + kappa * s(x)),

``kappa`` (``PlannerConfig.explore_sd``) standard deviations up. It is never
below g(m(x)), equals it where the topic is known (s = 0, so kappa = 0 is the
paper's greedy score exactly, and the oracle, whose map is known, is never
changed), and saturates below 1: a cell cannot be worth more than a certainly
interesting one (though it can outbid a probably interesting one: a large
kappa leaves such a patch for the unknown; docs/exploration.md measures it).

The regret selector scores the same candidate trajectories by the same u
under each temporary reward model (:func:`optimistic_reward` takes a stack
of weight vectors), so "the gain in planned reward if that label were known"
is a gain in the score the planner maximises.

Shapes: z (n, d) topic vectors, concentration (n,) (inf where observed),
weights (M, d + 1) with the intercept last (:func:`vehicle.reward.augment`);
results (M, n).
"""

from __future__ import annotations

import numpy as np

from corobot.vehicle.reward import sigmoid


def logit_sd(z: np.ndarray, concentration: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(M, n) standard deviation of w . z under Dirichlet(concentration * z) for each weight row."""
    w = np.asarray(weights, dtype=float)[:, :-1]  # the intercept has no variance
    z = np.asarray(z, dtype=float)
    first = z @ w.T  # (n, M) E[w . z]
    second = z @ (w * w).T  # (n, M) sum_k w_k^2 m_k
    shrink = 1.0 / (np.asarray(concentration, dtype=float) + 1.0)  # 0 where observed (inf)
    var = np.maximum(second - first * first, 0.0) * shrink[:, None]  # round-off may leave it a hair below 0
    return np.sqrt(var).T


def optimistic_reward(z: np.ndarray, concentration: np.ndarray, weights: np.ndarray, kappa: float) -> np.ndarray:
    """(M, n) sigmoid(w . z + b + kappa * sd): the reward at the logit's upper confidence bound."""
    weights = np.atleast_2d(np.asarray(weights, dtype=float))
    z = np.asarray(z, dtype=float)
    logits = (z @ weights[:, :-1].T + weights[:, -1]).T  # (M, n)
    return sigmoid(logits + kappa * logit_sd(z, concentration, weights))
