"""Differential Q-learning (Wan, Naik, Sutton 2021), no reference state.

    d = r - Rbar + max_a' Q(s',a') - Q(s,a);  Q(s,a) += g_k d;  Rbar += eta g_k d.
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    Algorithm,
    EpsilonGreedySettings,
    check_positive,
    epsilon_greedy_act,
    max_valid,
    setting,
    step_size,
)

CITATION = ("Wan, Naik, Sutton (2021), Learning and planning in average-reward Markov "
            "decision processes, ICML")
RBAR = 0  # scalars[RBAR]: the reward-rate estimate


@dataclass(frozen=True)
class DifferentialSettings(EpsilonGreedySettings):
    """Settings of Differential Q-learning."""

    eta: float = setting(0.1, "reward-rate step relative to the Q step, > 0")

    def validate(self) -> None:
        super().validate()
        check_positive("eta", self.eta)


EPSILON, PHI, THETA, ETA, TIE = DifferentialSettings.index("epsilon", "phi", "theta", "eta",
                                                            "ties")
act = epsilon_greedy_act(EPSILON, TIE)


@njit(inline="always")
def update(s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params,
           work, rng):
    counts[s, a] += 1
    future = max_valid(Q, s_next, valid, n_valid)
    td = r - scalars[RBAR] + future - Q[s, a]
    gamma = step_size(counts[s, a], params[PHI], params[THETA])
    Q[s, a] += gamma * td
    scalars[RBAR] += params[ETA] * gamma * td


ALGORITHM = Algorithm("differential", DifferentialSettings, act, update, CITATION)
