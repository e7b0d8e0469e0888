"""Average-payoff RL, Singh (1994) Algorithm 3 (the paper's "ARL" baseline).

Singh, "Reinforcement learning algorithms for average-payoff Markovian decision processes",
AAAI 1994; the reward-rate update with the TD error as in Wan, Naik, Sutton (2021):

    d = r - rho + max_a' Q(s',a') - Q(s,a);  Q(s,a) += g_k d;  rho += beta d,

with one reference pair pinned to Q = 0 (it is never updated), which fixes the free constant.
"""

from __future__ import annotations

from dataclasses import dataclass

from numba import njit

from .common import (
    Settings,
    check_exploration,
    check_state,
    check_unit,
    epsilon_greedy_act,
    max_valid,
    step_size,
)

CITATION = ("Singh (1994), Reinforcement learning algorithms for average-payoff Markovian "
            "decision processes, AAAI, Algorithm 3")

EPSILON, PHI, THETA, BETA, REF_STATE, REF_ACTION, TIE = range(7)
RHO = 0


@dataclass(frozen=True)
class ARLSettings(Settings):
    """Args:
        epsilon: exploration probability (paper: 0.01).
        phi, theta: Q step size phi / (k + theta).
        beta: reward-rate step size, in (0, 1].
        ref_state, ref_action: the pair pinned to Q = 0 (must be valid).
        ties: "random" or "lowest".
    """

    epsilon: float = 0.01
    phi: float = 1.0
    theta: float = 1.0
    beta: float = 0.01
    ref_state: int = 0
    ref_action: int = 0
    ties: str = "random"

    def validate(self) -> None:
        check_exploration(self)
        check_unit("beta", self.beta, open_low=True)
        check_state("ref_state", self.ref_state)
        check_state("ref_action", self.ref_action)


act = epsilon_greedy_act  # epsilon = params[EPSILON = 0], ties = params[TIE = last]


@njit(inline="always")
def update(s, a, r, s_next, t, q, table, counts, scalars, valid, n_valid, params, rng):
    counts[s, a] += 1
    future = max_valid(q, s_next, valid, n_valid)
    td = r - scalars[RHO] + future - q[s, a]
    if not (s == int(params[REF_STATE]) and a == int(params[REF_ACTION])):
        q[s, a] += step_size(counts[s, a], params[PHI], params[THETA]) * td
    scalars[RHO] += params[BETA] * td
