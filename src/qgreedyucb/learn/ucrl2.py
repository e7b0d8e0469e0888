"""UCRL2 (Jaksch, Ortner, Auer, "Near-optimal regret bounds for reinforcement learning",
JMLR 11, 2010): optimism over a confidence set of models, in doubling episodes.

It sees only ``(s, a, r, s')`` and learns a model over successor states. An episode ends
when the visits of a pair within it reach its visits before it (``nu >= max(1, N)``); the
next policy comes from extended value iteration (compiled, inside the loop) on the set of
models within, for each pair,

    |r~ - r^| <= sqrt(7 ln(2 S A t_k / delta) / (2 max(1, N))),
    ||p~ - p^||_1 <= sqrt(14 S ln(2 A t_k / delta) / max(1, N)),

run until the span of its update is below ``1 / sqrt(t_k)`` (the paper's rule). Rewards are
scaled to [0, 1] by the width of the known cost range (``reward_range``, see
:func:`planning.reward_scale`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from . import planning as pl
from .common import Algorithm, Settings, check_reward_range, check_unit, ix, setting

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = "Jaksch, Ortner, Auer (2010), JMLR 11, Figure 1 (UCRL2)"


@dataclass(frozen=True)
class UCRL2Settings(Settings):
    """Settings of UCRL2."""

    delta: float = setting(
        0.05, "confidence parameter of the model set, in (0, 1)", search=(1e-4, 0.5, "log")
    )
    reward_range: float = setting(
        0.0,
        "rewards are scaled from [-w, 0] to [0, 1]; w > 0, or "
        "0 for the system's largest per-slot cost",
    )

    def validate(self) -> None:
        check_unit("delta", self.delta, open_low=True, open_high=True)
        check_reward_range(self.reward_range)


DELTA, REWARD_RANGE = UCRL2Settings.index("delta", "reward_range")


def workspace(
    settings: UCRL2Settings, mdp: TabularMDP, optimal_policy: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The model workspace (counts, estimates, planning arrays); rewards scaled by cost range."""
    return pl.model_workspace(mdp, pl.reward_scale(settings.reward_range, mdp))


@njit(inline="always")
def plan(t_k, valid, n_valid, params, work):
    """Extended value iteration on the confidence set at the start of episode ``t_k``."""
    seen, reward_sum, prob, reward, radius = (
        work[pl.SEEN],
        work[pl.REWARD_SUM],
        work[pl.PROB],
        work[pl.REWARD],
        work[pl.RADIUS],
    )
    S, A, _ = seen.shape
    delta = params[DELTA]
    log_r = math.log(2.0 * S * A * t_k / delta)
    log_p = math.log(2.0 * A * t_k / delta)
    for s in range(S):
        for j in range(n_valid[s]):
            a = valid[s, j]
            n = 0.0
            for x in range(S):
                n += seen[s, a, x]
            m = max(1.0, n)
            for x in range(S):
                prob[s, a, x] = seen[s, a, x] / m
            reward[s, a] = min(1.0, reward_sum[s, a] / m + math.sqrt(7.0 * log_r / (2.0 * m)))
            radius[s, a] = math.sqrt(14.0 * S * log_p / m)
    pl.plan_model(work, valid, n_valid, 1, 1.0 / math.sqrt(t_k))


@njit(inline="always")
def update(
    s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
):
    """Count the transition; at a doubling episode's end, plan optimistically over the confidence
    set."""
    counts[ix(s), ix(a)] += 1
    pl.observe(s, a, r, s_next, work)
    episode = work[pl.EPISODE]
    before = counts[ix(s), ix(a)] - episode[s, a]
    if episode[s, a] >= max(1.0, before):  # the doubling criterion: a new episode
        plan(t + 1.0, valid, n_valid, params, work)
        for x in range(episode.shape[0]):
            for y in range(episode.shape[1]):
                episode[x, y] = 0.0


ALGORITHM = Algorithm(
    "ucrl2",
    UCRL2Settings,
    pl.model_act,
    update,
    CITATION,
    make_workspace=workspace,
    policy=pl.model_policy,
)
