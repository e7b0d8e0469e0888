"""Posterior sampling (PSRL) with TSDE episodes: Ouyang, Gagrani, Nayyar, Jain, "Learning
unknown Markov decision processes: a Thompson sampling approach", NeurIPS 2017.

It sees only ``(s, a, r, s')``. Each pair's successor law has a Dirichlet posterior
(``prior`` pseudo-counts per successor state; Ouyang et al. use 1); at the start of an
episode one model is drawn from the posteriors and its optimal policy (compiled value
iteration, span below ``tol``) is followed. An episode ends when it is longer than the one
before it, or when a pair's visits have doubled since it began (TSDE's two rules). Rewards,
scaled to [0, 1] (``reward_range``, see :func:`planning.reward_scale`), are drawn from a
normal posterior around their mean with variance ``1 / (n + 1)`` (prior mean 1, one
pseudo-observation), clipped to [0, 1]: the paper leaves the reward model open.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from . import planning as pl
from .common import Algorithm, Settings, check_positive, check_reward_range, ix, setting
from .rng import gamma, normal

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = "Ouyang, Gagrani, Nayyar, Jain (2017), NeurIPS, Algorithm 1 (TSDE)"


@dataclass(frozen=True)
class PSRLSettings(Settings):
    """Settings of posterior sampling."""

    prior: float = setting(
        1.0, "Dirichlet prior count per successor state, > 0", search=(0.01, 10.0, "log")
    )
    tol: float = setting(
        1e-4, "span tolerance of value iteration on the drawn model (rewards in [0, 1]), > 0"
    )
    reward_range: float = setting(
        0.0,
        "rewards are scaled from [-w, 0] to [0, 1]; w > 0, or "
        "0 for the system's largest per-slot cost",
    )

    def validate(self) -> None:
        check_positive("prior", self.prior)
        check_positive("tol", self.tol)
        check_reward_range(self.reward_range)


PRIOR, TOL, REWARD_RANGE = PSRLSettings.index("prior", "tol", "reward_range")


def workspace(
    settings: PSRLSettings, mdp: TabularMDP, optimal_policy: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The model workspace (counts, drawn model, planning arrays); rewards scaled by cost range."""
    return pl.model_workspace(mdp, pl.reward_scale(settings.reward_range, mdp))


@njit(inline="always")
def plan(valid, n_valid, params, work, rng):
    """Draw a model from the posteriors and plan on it."""
    seen, reward_sum = work[pl.SEEN], work[pl.REWARD_SUM]
    prob, reward = work[pl.PROB], work[pl.REWARD]
    S = seen.shape[0]
    prior = params[PRIOR]
    for s in range(S):
        for j in range(n_valid[s]):
            a = valid[s, j]
            total = 0.0
            n = 0.0
            for x in range(S):
                g = gamma(rng, prior + seen[s, a, x])
                prob[s, a, x] = g
                total += g
                n += seen[s, a, x]
            for x in range(S):
                prob[s, a, x] /= total
            mean = (reward_sum[s, a] + 1.0) / (n + 1.0)
            reward[s, a] = min(1.0, max(0.0, mean + normal(rng) / math.sqrt(n + 1.0)))
    pl.plan_model(work, valid, n_valid, 0, params[TOL])


@njit(inline="always")
def update(
    s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
):
    """Count the transition; at an episode's end, draw a model and plan on it."""
    counts[ix(s), ix(a)] += 1
    pl.observe(s, a, r, s_next, work)
    stats, episode = work[pl.STATS], work[pl.EPISODE]
    length = t - stats[pl.START] + 1.0
    before = counts[ix(s), ix(a)] - episode[s, a]
    if length > stats[pl.PREVIOUS] or counts[ix(s), ix(a)] > 2.0 * before:  # TSDE's two rules
        stats[pl.PREVIOUS] = length
        stats[pl.START] = t + 1.0
        plan(valid, n_valid, params, work, rng)
        for x in range(episode.shape[0]):
            for y in range(episode.shape[1]):
                episode[x, y] = 0.0


ALGORITHM = Algorithm(
    "psrl",
    PSRLSettings,
    pl.model_act,
    update,
    CITATION,
    make_workspace=workspace,
    policy=pl.model_policy,
)
