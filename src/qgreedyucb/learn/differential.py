"""Differential Q-learning (Wan, Naik, Sutton 2021), no reference state.

d = r - Rbar + max_a' Q(s',a') - Q(s,a);  Q(s,a) += g_k d;  Rbar += eta g_k d.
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
    check_positive,
    epsilon_greedy_act,
    ix,
    setting,
    step_rate,
)

CITATION = (
    "Wan, Naik, Sutton (2021), Learning and planning in average-reward Markov "
    "decision processes, ICML"
)
RBAR = 0  # scalars[RBAR]: the reward-rate estimate


@dataclass(frozen=True)
class DifferentialSettings(EpsilonGreedySettings):
    """Settings of Differential Q-learning."""

    eta: float = setting(
        0.1, "reward-rate step relative to the Q step, > 0", search=(1e-3, 10.0, "log")
    )

    def validate(self) -> None:
        super().validate()
        check_positive("eta", self.eta)


EPSILON, ETA, TIE = DifferentialSettings.index("epsilon", "eta", "ties")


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
        """One slot of Differential Q-learning: the TD update and the reward rate."""
        counts[ix(s), ix(a)] += 1
        future = best(Q, s_next, valid, n_valid, work, 0)
        td = r - scalars[RBAR] + future - Q[ix(s), ix(a)]
        gamma = learning_rate(params, counts[ix(s), ix(a)], t)
        Q[ix(s), ix(a)] += gamma * td
        scalars[RBAR] += params[ETA] * gamma * td

    return epsilon_greedy_act(EPSILON, TIE, readers, fixed), update


act, update = kernels()
ALGORITHM = Algorithm("differential", DifferentialSettings, act, update, CITATION, kernels=kernels)
