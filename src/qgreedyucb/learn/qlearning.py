"""RVI Q-learning with epsilon-greedy exploration (Abounadi, Bertsekas, Borkar 2001).

The paper's "Q-learning" baseline (its reference [zhao2019reinforcement]):

    Q(s,a) <- Q(s,a) + g_k (r + max_a' Q(s',a') - f(Q) - Q(s,a)),  f(Q) = max_v Q(i, v).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from numba import njit

from ..caches import process_cache
from .common import (
    PLAIN,
    Algorithm,
    EpsilonGreedySettings,
    Fixed,
    epsilon_greedy_act,
    ix,
    setting,
    step_rate,
)

CITATION = (
    "Abounadi, Bertsekas, Borkar (2001), Learning algorithms for Markov decision "
    "processes with average cost, SIAM J. Control Optim. 40(3)"
)


@dataclass(frozen=True)
class QLearningSettings(EpsilonGreedySettings):
    """Settings of RVI Q-learning."""

    reference: int = setting(0, "reference state i of f(Q) = max_v Q(i, v)", state=True)


EPSILON, REFERENCE, TIE = QLearningSettings.index("epsilon", "reference", "ties")


@process_cache
def kernels(readers: tuple[Any, ...] = PLAIN, fixed: Fixed = ()) -> tuple[Any, Any]:
    """``act`` and ``update`` reading the tables through ``readers`` (see common.PLAIN),
    the choices in ``fixed`` compiled in (common.param_reader)."""
    best = readers[0]
    learning_rate = step_rate(fixed)

    @njit(inline="always")
    def update(
        s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
    ):
        """One slot of RVI Q-learning: the TD update with f(Q) = max_v Q(reference, v)."""
        counts[ix(s), ix(a)] += 1
        offset = best(Q, int(params[REFERENCE]), valid, n_valid, work, 0)
        future = best(Q, s_next, valid, n_valid, work, 0)
        Q[ix(s), ix(a)] += learning_rate(params, counts[ix(s), ix(a)], t) * (
            r + future - offset - Q[ix(s), ix(a)]
        )

    return epsilon_greedy_act(EPSILON, TIE, readers, fixed), update


act, update = kernels()
ALGORITHM = Algorithm(
    "qlearning", QLearningSettings, act, update, CITATION, in_paper=True, kernels=kernels
)
