"""RVI Q-learning with epsilon-greedy exploration (Abounadi, Bertsekas, Borkar 2001).

The paper's "Q-learning" baseline (its reference [zhao2019reinforcement]):

    Q(s,a) <- Q(s,a) + g_k (r + max_a' Q(s',a') - f(Q) - Q(s,a)),  f(Q) = max_v Q(i, v).
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    Settings,
    check_exploration,
    check_state,
    epsilon_greedy_act,
    max_valid,
    step_size,
)

CITATION = ("Abounadi, Bertsekas, Borkar (2001), Learning algorithms for Markov decision "
            "processes with average cost, SIAM J. Control Optim. 40(3)")

EPSILON, PHI, THETA, REFERENCE, TIE = range(5)


@dataclass(frozen=True)
class QLearningSettings(Settings):
    """Args:
        epsilon: exploration probability, in [0, 1] (paper: 0.01).
        phi, theta: step size phi / (k + theta), k the pair's visit count.
        reference: reference state i of f(Q).
        ties: "random" or "lowest".
    """

    epsilon: float = 0.01
    phi: float = 1.0
    theta: float = 1.0
    reference: int = 0
    ties: str = "random"

    def validate(self) -> None:
        check_exploration(self)
        check_state("reference", self.reference)


act = epsilon_greedy_act  # epsilon = params[EPSILON = 0], ties = params[TIE = last]


@njit(inline="always")
def update(s, a, r, s_next, t, q, table, counts, scalars, valid, n_valid, params, rng):
    counts[s, a] += 1
    offset = max_valid(q, int(params[REFERENCE]), valid, n_valid)
    future = max_valid(q, s_next, valid, n_valid)
    q[s, a] += step_size(counts[s, a], params[PHI], params[THETA]) * (
        r + future - offset - q[s, a])
