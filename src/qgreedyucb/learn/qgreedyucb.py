"""Q-greedyUCB (paper Algorithm 1 with Eq. 3): RVI Q-learning with a UCB bonus.

Zhao, Lee, Chen, "Q-greedyUCB: a New Exploration Policy for Adaptive and Resource-efficient
Scheduling". Acts greedily on Q-hat, the running minimum of Q (line 9), which starts at 0:
with negative rewards an untried pair looks best, so every action is tried. Update (Eq. 3):

    Q(s,a) <- (1 - g_k) Q(s,a) + g_k (r + max_a' Q(s',a') - max_v Q(i,v) + b_k),
    b_k = sigma sqrt(ln(S A k t / delta) / k),   g_k = phi / (k + theta),  k = N(s,a)

(the step size g_k by the rule ``step``: :class:`.common.StepSettings`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ..caches import process_cache
from .common import (
    PLAIN,
    TIES,
    Algorithm,
    Fixed,
    StepSettings,
    check_exploration,
    check_positive,
    check_unit,
    check_whole,
    ix,
    param_reader,
    setting,
    step_rate,
)
from .rng import randint, uniform

CITATION = "Zhao, Lee, Chen: Q-greedyUCB, Algorithm 1 and Eq. (3)"


@dataclass(frozen=True)
class QGreedyUCBSettings(StepSettings):
    """Settings of Q-greedyUCB; each of the paper's ambiguities is one of them."""

    sigma: float = setting(
        1.0, "exploration weight of the bonus, > 0 (paper: 1)", search=(0.01, 10.0, "log")
    )
    delta: float = setting(
        0.01,
        "confidence parameter in ln(SAkt/delta), in (0, 1) (paper: 0.01)",
        search=(1e-4, 0.5, "log"),
    )
    reference: int = setting(
        0, "reference state i of max_v Q(i, v) (0 keeps the Q-hat = 0 start optimistic)", state=True
    )
    ties: str = setting("random", "tie-breaking among maximisers", choices=TIES)
    epsilon: float = setting(
        0.0,
        "probability of a uniform valid action instead (the "
        "journal variant's mix; 0 as in Algorithm 1)",
    )
    target: str = setting(
        "q", "next-state value from Q (Eq. 3 as printed) or Q-hat", choices=("q", "qhat")
    )
    n_states: int = setting(0, "S inside the log factor; 0 means the MDP's own")
    n_actions: int = setting(0, "A inside the log factor; 0 means the MDP's own")

    def validate(self) -> None:
        check_exploration(self)
        check_positive("sigma", self.sigma)
        check_unit("delta", self.delta, open_low=True, open_high=True)
        check_whole("n_states", self.n_states)
        check_whole("n_actions", self.n_actions)


(SIGMA, DELTA, REFERENCE, TIE, EPSILON, TARGET, N_STATES, N_ACTIONS) = QGreedyUCBSettings.index(
    "sigma",
    "delta",
    "reference",
    "ties",
    "epsilon",
    "target",
    "n_states",
    "n_actions",
)


@process_cache
def kernels(readers: tuple[Any, ...] = PLAIN, fixed: Fixed = ()) -> tuple[Any, Any]:
    """``act`` and ``update`` reading the tables through ``readers`` (see common.PLAIN),
    the choices in ``fixed`` compiled in (common.param_reader)."""
    best, argmax = readers[0], readers[1]
    ties, target = param_reader(TIE, fixed), param_reader(TARGET, fixed)
    learning_rate = step_rate(fixed)

    @njit(inline="always")
    def act(s, t, Q, Qhat, counts, scalars, valid, n_valid, params, work, rng):
        """Algorithm 1, line 4: ``argmax_a Q-hat(s, a)`` (optionally epsilon-mixed)."""
        if params[EPSILON] > 0.0 and uniform(rng) < params[EPSILON]:
            a = valid[s, randint(rng, n_valid[s])]
        else:
            a = argmax(Qhat, s, valid, n_valid, ties(params) == 0.0, rng, work, 1)
        return a

    @njit(inline="always")
    def update(
        s, a, outcome, r, s_next, t, Q, Qhat, counts, scalars, valid, n_valid, params, work, rng
    ):
        """Algorithm 1, lines 6-9."""
        row, col = ix(s), ix(a)
        counts[row, col] += 1
        k = counts[row, col]
        offset = best(Q, int(params[REFERENCE]), valid, n_valid, work, 0)
        if target(params) == 1.0:
            future = best(Qhat, s_next, valid, n_valid, work, 1)
        else:
            future = best(Q, s_next, valid, n_valid, work, 0)
        bonus = 0.0
        if params[SIGMA] > 0.0:
            bonus = params[SIGMA] * math.sqrt(
                math.log(params[N_STATES] * params[N_ACTIONS] * k * t / params[DELTA]) / k
            )
        gamma = learning_rate(params, k, t)
        Q[row, col] = (1.0 - gamma) * Q[row, col] + gamma * (r + future - offset + bonus)
        if Q[row, col] < Qhat[row, col]:
            Qhat[row, col] = Q[row, col]

    return act, update


act, update = kernels()


def prepare(settings: QGreedyUCBSettings, n_states: int, n_actions: int) -> np.ndarray:
    """Kernel parameters, with S and A filled in from the MDP unless set."""
    params = settings.to_params()
    params[N_STATES] = settings.n_states or n_states
    params[N_ACTIONS] = settings.n_actions or n_actions
    return params


def power_params(params: np.ndarray) -> np.ndarray:
    """The power table's parameters in the constrained form: no bonus (the bonus is the
    delay table's; the combined value counts it once)."""
    out = params.copy()
    out[SIGMA] = 0.0
    return out


ALGORITHM = Algorithm(
    "qgreedyucb",
    QGreedyUCBSettings,
    act,
    update,
    CITATION,
    in_paper=True,
    prepare=prepare,
    kernels=kernels,
    acts_on="table",
    power_params=power_params,
)
