"""R-learning (Schwartz 1993), as in Sutton and Barto (1998), Fig. 6.17.

    Q(s,a) += g_k (r - rho + max_a' Q(s',a') - Q(s,a)),
    on greedy steps only: rho += beta (r - rho + max_a' Q(s',a') - max_a Q(s,a)).

A step counts as greedy when the action taken had the highest Q at the time it was chosen.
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
    check_unit,
    epsilon_greedy_act,
    ix,
    setting,
    step_rate,
)

CITATION = (
    "Schwartz (1993), A reinforcement learning method for maximizing undiscounted rewards, ICML"
)
RHO = 0  # scalars[RHO]: the reward-rate estimate


@dataclass(frozen=True)
class RLearningSettings(EpsilonGreedySettings):
    """Settings of R-learning."""

    beta: float = setting(0.01, "reward-rate step size, in (0, 1]", search=(1e-4, 0.5, "log"))

    def validate(self) -> None:
        super().validate()
        check_unit("beta", self.beta, open_low=True)


EPSILON, BETA, TIE = RLearningSettings.index("epsilon", "beta", "ties")


@process_cache
def kernels(readers: tuple[Any, ...] = PLAIN, fixed: Fixed = ()) -> tuple[Any, Any]:
    """``act`` and ``update`` reading the tables through ``readers`` (see common.PLAIN),
    the choices in ``fixed`` compiled in (common.param_reader)."""
    best, is_greedy = readers[0], readers[2]
    learning_rate = step_rate(fixed)

    @njit(inline="always")
    def update(
        s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
    ):
        """One slot of R-learning: the TD update, and the reward rate after greedy steps."""
        counts[ix(s), ix(a)] += 1
        best_here = best(Q, s, valid, n_valid, work, 0)
        greedy = is_greedy(Q, s, a, valid, n_valid, work, 0)
        future = best(Q, s_next, valid, n_valid, work, 0)
        Q[ix(s), ix(a)] += learning_rate(params, counts[ix(s), ix(a)], t) * (
            r - scalars[RHO] + future - Q[ix(s), ix(a)]
        )
        if greedy:
            scalars[RHO] += params[BETA] * (r - scalars[RHO] + future - best_here)

    return epsilon_greedy_act(EPSILON, TIE, readers, fixed), update


act, update = kernels()
ALGORITHM = Algorithm("rlearning", RLearningSettings, act, update, CITATION, kernels=kernels)
