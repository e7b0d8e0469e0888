"""Optimistic discounted Q-learning (Wei, Jafarnia-Jahromi, Luo, Sharma, Jain, "Model-free
reinforcement learning in infinite-horizon average-reward Markov decision processes",
ICML 2020, Algorithm 1), with the step sizes and bonus of the authors' code
(github.com/bahh723/model-free-rl-algos, ``OptimisticDiscountedAgent``):

    H = gamma / (1 - gamma),  a_n = (H + 1) / (H + n),  b_n = c sqrt(H / n),
    Q(s,a) <- (1 - a_n) Q(s,a) + a_n (r + gamma V^(s') + b_n),
    Q^(s,a) <- min(Q^(s,a), Q(s,a)),  V^(s) <- max_a Q^(s,a),

starting from Q = Q^ = V^ = H, acting greedily on Q^ (lowest action on ties, as the code's
``argmax``). It sees only ``(s, a, r, s')``. Where this differs from that code: rewards are
scaled from [-w, 0] to [0, 1] (``reward_range``, see :func:`planning.reward_scale`; the
code's test problems have rewards in [0, 1] already), and only valid actions are considered.
The paper's bonus ``4 sp(v*) sqrt(H ln(2T/delta) / n)`` is the code's with ``c`` in place of
its constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from .common import (
    Algorithm,
    Settings,
    argmax_valid,
    check_positive,
    check_reward_range,
    check_unit,
    ix,
    max_valid,
    setting,
)
from .planning import reward_scale

if TYPE_CHECKING:
    from ..mdp import TabularMDP

CITATION = (
    "Wei, Jafarnia-Jahromi, Luo, Sharma, Jain (2020), ICML, Algorithm 1 (optimistic "
    "discounted Q-learning)"
)
V_HAT, CONSTANTS = 0, 1  # work[...]
HORIZON, BONUS, INV_SCALE = 0, 1, 2  # work[CONSTANTS][...]: H, c sqrt(H), 1 / w


@dataclass(frozen=True)
class OptimisticQSettings(Settings):
    """Settings of optimistic discounted Q-learning (defaults: the authors' code)."""

    gamma: float = setting(
        0.99, "discount factor, in (0, 1) (code: 0.99)", search=(0.9, 0.9999, "linear")
    )
    c: float = setting(1.0, "bonus scale of c sqrt(H/n), > 0 (code: 1)", search=(0.01, 10.0, "log"))
    reward_range: float = setting(
        0.0,
        "rewards are scaled from [-w, 0] to [0, 1]; w > 0, or "
        "0 for the system's largest per-slot cost",
    )

    def validate(self) -> None:
        check_unit("gamma", self.gamma, open_low=True, open_high=True)
        check_positive("c", self.c)
        check_reward_range(self.reward_range)


GAMMA, C, REWARD_RANGE = OptimisticQSettings.index("gamma", "c", "reward_range")


def workspace(
    settings: OptimisticQSettings, mdp: TabularMDP, optimal_policy: np.ndarray
) -> tuple[np.ndarray, ...]:
    """The start values H, and the constants H, c sqrt(H) and the reward scale."""
    H = horizon(settings)
    constants = np.array(
        [H, settings.c * math.sqrt(H), 1.0 / reward_scale(settings.reward_range, mdp)]
    )
    return (np.full(mdp.n_states, H), constants)


def horizon(settings: OptimisticQSettings) -> float:
    """H = gamma / (1 - gamma), the value Q, Q^ and V^ start from."""
    return settings.gamma / (1.0 - settings.gamma)


@njit(inline="always")
def act(s, t, Q, table, counts, scalars, valid, n_valid, params, work, rng):
    """The greedy action on the optimistic values (random ties)."""
    return argmax_valid(Q, s, valid, n_valid, False, rng)


@njit(inline="always")
def update(
    s, a, outcome, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, work, rng
):
    """``Q`` holds Q^ (the greedy table), ``table`` the plain Q."""
    counts[ix(s), ix(a)] += 1
    n = counts[ix(s), ix(a)]
    constants = work[CONSTANTS]
    H = constants[HORIZON]
    step = (H + 1.0) / (H + n)
    target = (
        1.0
        + r * constants[INV_SCALE]
        + params[GAMMA] * work[V_HAT][s_next]
        + constants[BONUS] / math.sqrt(n)
    )
    table[ix(s), ix(a)] = (1.0 - step) * table[ix(s), ix(a)] + step * target
    if table[ix(s), ix(a)] < Q[ix(s), ix(a)]:  # Q^ falls, and with it perhaps V^(s)
        Q[ix(s), ix(a)] = table[ix(s), ix(a)]
        work[V_HAT][s] = max_valid(Q, s, valid, n_valid)


ALGORITHM = Algorithm(
    "optimistic_q",
    OptimisticQSettings,
    act,
    update,
    CITATION,
    make_workspace=workspace,
    start_value=horizon,
)
