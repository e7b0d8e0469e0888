"""R-learning (Schwartz 1993), as in Sutton and Barto (1998), Fig. 6.17.

    Q(s,a) += g_k (r - rho + max_a' Q(s',a') - Q(s,a)),
    on greedy steps only: rho += beta (r - rho + max_a' Q(s',a') - max_a Q(s,a)).

A step counts as greedy when the action taken had the highest Q at the time it was chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    Settings,
    check_exploration,
    check_unit,
    epsilon_greedy_act,
    max_valid,
    step_size,
)

CITATION = ("Schwartz (1993), A reinforcement learning method for maximizing undiscounted "
            "rewards, ICML")

EPSILON, PHI, THETA, BETA, TIE = range(5)
RHO = 0


@dataclass(frozen=True)
class RLearningSettings(Settings):
    """Args:
        epsilon: exploration probability (0.01 as for the paper's baselines).
        phi, theta: Q step size phi / (k + theta).
        beta: reward-rate step size, in (0, 1].
        ties: "random" or "lowest".
    """

    epsilon: float = 0.01
    phi: float = 1.0
    theta: float = 1.0
    beta: float = 0.01
    ties: str = "random"

    def validate(self) -> None:
        check_exploration(self)
        check_unit("beta", self.beta, open_low=True)


act = epsilon_greedy_act  # epsilon = params[EPSILON = 0], ties = params[TIE = last]


@njit(inline="always")
def update(s, a, r, s_next, t, q, table, counts, scalars, valid, n_valid, params, rng):
    counts[s, a] += 1
    best_here = max_valid(q, s, valid, n_valid)
    greedy = q[s, a] == best_here
    future = max_valid(q, s_next, valid, n_valid)
    q[s, a] += step_size(counts[s, a], params[PHI], params[THETA]) * (
        r - scalars[RHO] + future - q[s, a])
    if greedy:
        scalars[RHO] += params[BETA] * (r - scalars[RHO] + future - best_here)
