"""RVI Q-learning with epsilon-greedy exploration (Abounadi, Bertsekas, Borkar 2001).

The paper's "Q-learning" baseline (its reference [zhao2019reinforcement]):

    Q(s,a) <- Q(s,a) + g_k (r + max_a' Q(s',a') - f(Q) - Q(s,a)),  f(Q) = max_v Q(i, v).
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    TIES,
    Algorithm,
    Settings,
    check_exploration,
    epsilon_greedy_act,
    max_valid,
    setting,
    step_size,
)

CITATION = ("Abounadi, Bertsekas, Borkar (2001), Learning algorithms for Markov decision "
            "processes with average cost, SIAM J. Control Optim. 40(3)")


@dataclass(frozen=True)
class QLearningSettings(Settings):
    """Settings of RVI Q-learning."""

    epsilon: float = setting(0.01, "exploration probability, in [0, 1] (paper: 0.01)")
    phi: float = setting(1.0, "step size phi/(k+theta): phi > 0 (paper: 1)")
    theta: float = setting(1.0, "step size phi/(k+theta): theta > 0 (paper: 1)")
    reference: int = setting(0, "reference state i of f(Q) = max_v Q(i, v)", state=True)
    ties: str = setting("random", "tie-breaking among maximisers", choices=TIES)

    def validate(self) -> None:
        check_exploration(self)


EPSILON, PHI, THETA, REFERENCE, TIE = QLearningSettings.index(
    "epsilon", "phi", "theta", "reference", "ties")
act = epsilon_greedy_act(EPSILON, TIE)


@njit(inline="always")
def update(s, a, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, rng):
    counts[s, a] += 1
    offset = max_valid(Q, int(params[REFERENCE]), valid, n_valid)
    future = max_valid(Q, s_next, valid, n_valid)
    Q[s, a] += step_size(counts[s, a], params[PHI], params[THETA]) * (
        r + future - offset - Q[s, a])


ALGORITHM = Algorithm("qlearning", QLearningSettings, act, update, CITATION, in_paper=True)
