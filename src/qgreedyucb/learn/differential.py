"""Differential Q-learning (Wan, Naik, Sutton 2021), no reference state.

    d = r - Rbar + max_a' Q(s',a') - Q(s,a);  Q(s,a) += g_k d;  Rbar += eta g_k d.
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    Settings,
    check_exploration,
    check_positive,
    epsilon_greedy_act,
    max_valid,
    step_size,
)

CITATION = ("Wan, Naik, Sutton (2021), Learning and planning in average-reward Markov "
            "decision processes, ICML")

EPSILON, PHI, THETA, ETA, TIE = range(5)
RBAR = 0


@dataclass(frozen=True)
class DifferentialSettings(Settings):
    """Args:
        epsilon: exploration probability (0.01 as for the paper's baselines).
        phi, theta: step size phi / (k + theta).
        eta: reward-rate step relative to the Q step, > 0.
        ties: "random" or "lowest".
    """

    epsilon: float = 0.01
    phi: float = 1.0
    theta: float = 1.0
    eta: float = 0.1
    ties: str = "random"

    def validate(self) -> None:
        check_exploration(self)
        check_positive("eta", self.eta)


act = epsilon_greedy_act  # epsilon = params[EPSILON = 0], ties = params[TIE = last]


@njit(inline="always")
def update(s, a, r, s_next, t, q, table, counts, scalars, valid, n_valid, params, rng):
    counts[s, a] += 1
    future = max_valid(q, s_next, valid, n_valid)
    td = r - scalars[RBAR] + future - q[s, a]
    gamma = step_size(counts[s, a], params[PHI], params[THETA])
    q[s, a] += gamma * td
    scalars[RBAR] += params[ETA] * gamma * td
