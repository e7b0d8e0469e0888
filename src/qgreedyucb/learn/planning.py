"""Planning inside the compiled loop: (extended) relative value iteration on a model.

Model-based learners (``certainty``, ``psrl``, ``ucrl2``) re-plan at episode boundaries from
inside the loop, so the planner allocates nothing: every array it writes is handed to it
from the learner's workspace.

The model: ``succ`` (S, A, K) successor states, ``prob`` (S, A, K) their probabilities,
``reward`` (S, A) expected rewards; pairs outside ``valid`` are never read. With a
``radius`` > 0 for a pair, the probabilities are not fixed but any law within that L1
distance of ``prob`` (Jaksch, Ortner, Auer 2010, Fig. 2): ``sign = 1`` picks the best one
(optimism, extended value iteration), ``sign = -1`` the worst (a pessimistic, robust plan).

Value iteration runs on the aperiodic transform ``P' = tau P + (1 - tau) I`` (Puterman 1994,
Sec. 8.5.4), which has the same optimal policies and ``g' = tau g``, so it converges on
periodic chains too; it stops when the span of ``T h - h`` is below ``tol`` (then the greedy
policy's gain is within ``tol`` of the model's optimum).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from .common import follow_work_policy


@njit(inline="always")
def _order_by_value(h: np.ndarray, states: np.ndarray, n: int, order: np.ndarray) -> None:
    """``order[:n]``: positions 0..n-1 sorted by ``h[states[position]]``, highest first
    (insertion sort: n is small, or the order is nearly sorted already)."""
    for i in range(n):
        order[i] = i
    for i in range(1, n):
        j = i
        while j > 0 and h[states[order[j - 1]]] < h[states[order[j]]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1


@njit(inline="always")
def _sort_states(h: np.ndarray, order: np.ndarray) -> None:
    """Re-sort ``order`` (a permutation of the states) by ``h``, highest first, in place."""
    for i in range(1, order.shape[0]):
        j = i
        while j > 0 and h[order[j - 1]] < h[order[j]]:
            order[j - 1], order[j] = order[j], order[j - 1]
            j -= 1


@njit(inline="always")
def _continuation(
    s: int,
    a: int,
    h: np.ndarray,
    succ: np.ndarray,
    prob: np.ndarray,
    radius: float,
    sign: int,
    identity: bool,
    order: np.ndarray,
    tmp: np.ndarray,
) -> float:
    """``sum_k p_k h[succ[s, a, k]]`` for the law ``p`` the radius and sign allow."""
    K = succ.shape[2]
    if radius <= 0.0 or sign == 0:
        v = 0.0
        for k in range(K):
            pk = prob[s, a, k]
            if pk > 0.0:
                v += pk * h[succ[s, a, k]]
        return v
    if not identity:  # successors are few: order them here (order[:K] is scratch)
        for k in range(K):
            tmp[k] = h[succ[s, a, k]]
        for i in range(K):
            order[i] = i
        for i in range(1, K):
            j = i
            while j > 0 and tmp[order[j - 1]] < tmp[order[j]]:
                order[j - 1], order[j] = order[j], order[j - 1]
                j -= 1
    # position of the favoured successor: the best (optimism) or the worst (pessimism)
    first = 0 if sign > 0 else K - 1
    step = 1 if sign > 0 else -1
    for k in range(K):
        tmp[k] = prob[s, a, k]
    top = order[first]
    tmp[top] = min(1.0, tmp[top] + radius / 2.0)
    excess = -1.0
    for k in range(K):
        excess += tmp[k]
    i = first + step * (K - 1)  # from the other end
    while excess > 0.0 and i != first:
        low = order[i]
        cut = min(excess, tmp[low])
        tmp[low] -= cut
        excess -= cut
        i -= step
    v = 0.0
    for k in range(K):
        if tmp[k] > 0.0:
            v += tmp[k] * h[succ[s, a, k]]
    return v


@njit(inline="always")
def value_iteration(
    succ: np.ndarray,
    prob: np.ndarray,
    reward: np.ndarray,
    radius: np.ndarray,
    sign: int,
    identity: bool,
    valid: np.ndarray,
    n_valid: np.ndarray,
    h: np.ndarray,
    w: np.ndarray,
    order: np.ndarray,
    tmp: np.ndarray,
    policy: np.ndarray,
    tau: float,
    tol: float,
    max_sweeps: int,
) -> tuple[float, int]:
    """Relative value iteration on the model, warm-started from ``h``.

    Args:
        radius: (S, A) L1 radius of each pair's law (zeros: the plain model).
        sign: 1 optimistic, -1 pessimistic, 0 the plain model.
        identity: ``succ[s, a, k] == k`` for every pair (K = S): the successors are all the
            states, ordered once per sweep instead of once per pair.
        h: (S,) relative values, updated in place (``h[0] = 0`` on return).
        w: scratch of shape (S,).
        order: scratch of shape (max(S, K),), int64.
        tmp: scratch of shape (K,).
        policy: (S,) written with the greedy action of the last sweep.

    Returns:
        ``(gain, sweeps)``: the model's optimal gain (midpoint of the span bounds) and the
        sweeps taken.
    """
    S = h.shape[0]
    gain = 0.0
    sweeps = 0
    if identity and sign != 0:
        for i in range(S):
            order[i] = i
    for sweep in range(max_sweeps):
        sweeps = sweep + 1
        if identity and sign != 0:
            _sort_states(h, order)
        lo = np.inf
        hi = -np.inf
        for s in range(S):
            best = -np.inf
            arg = valid[s, 0]
            for j in range(n_valid[s]):
                a = valid[s, j]
                v = reward[s, a] + _continuation(
                    s, a, h, succ, prob, radius[s, a], sign, identity, order, tmp
                )
                if v > best:
                    best = v
                    arg = a
            policy[s] = arg
            d = best - h[s]
            w[s] = h[s] + tau * d
            lo = min(lo, d)
            hi = max(hi, d)
        offset = w[0]
        for s in range(S):
            h[s] = w[s] - offset
        gain = 0.5 * (lo + hi)
        if hi - lo < tol:
            break
    return gain, sweeps


# --- the workspace of a learner that models (s, a) -> s' from what it sees ---------------------

# work[...] of ucrl2 and psrl, in this order (see model_workspace)
(SUCC, SEEN, REWARD_SUM, PROB, REWARD, RADIUS, H, W, ORDER, TMP, POLICY, EPISODE, STATS) = range(13)
START, EPISODES, SWEEPS, PREVIOUS, SCALE = range(5)  # work[STATS][...]
TAU = 0.5  # the aperiodic transform of value iteration
MAX_SWEEPS = 100_000  # a plan stops at its tolerance long before (warm-started: 10-1000)


model_act, model_policy = follow_work_policy(POLICY)


def reward_scale(setting_value: float, mdp: Any) -> float:
    """The width ``w`` of the reward interval ``[-w, 0]`` a learner that needs rewards in
    [0, 1] scales by (``r' = 1 + r / w``): the setting, or when 0 the system's largest cost
    of one slot (the costs are known, so is their range)."""
    if setting_value > 0:
        return float(setting_value)
    low = float(np.min(np.where(mdp.valid[:, :, None], mdp.next_reward, 0.0)))
    return max(-low, 1e-12)


def model_workspace(mdp: Any, scale: float) -> tuple[np.ndarray, ...]:
    """Room for a model over successor states (K = S): counts, estimates, a plan."""
    S, A = mdp.valid.shape
    succ = np.broadcast_to(np.arange(S, dtype=np.int64), (S, A, S)).copy()
    stats = np.zeros(5)
    stats[START] = 1.0
    stats[SCALE] = scale
    first_valid = mdp.greedy(np.zeros(mdp.valid.shape))  # lowest valid action: plan 0
    return (
        succ,
        np.zeros((S, A, S)),
        np.zeros((S, A)),
        np.zeros((S, A, S)),
        np.zeros((S, A)),
        np.zeros((S, A)),
        np.zeros(S),
        np.zeros(S),
        np.zeros(S, dtype=np.int64),
        np.zeros(S),
        first_valid,
        np.zeros((S, A)),
        stats,
    )


@njit(inline="always")
def observe(s: int, a: int, r: float, s_next: int, work: Any) -> None:
    """Count one transition in the model, its reward scaled to [0, 1]."""
    work[SEEN][s, a, s_next] += 1.0
    work[REWARD_SUM][s, a] += 1.0 + r / work[STATS][SCALE]
    work[EPISODE][s, a] += 1.0


@njit(inline="always")
def plan_model(work: Any, valid: np.ndarray, n_valid: np.ndarray, sign: int, tol: float) -> None:
    """Value iteration on the workspace's model (``PROB``, ``REWARD``, ``RADIUS``) into its
    ``POLICY``, counting the episode and the sweeps."""
    _, sweeps = value_iteration(
        work[SUCC],
        work[PROB],
        work[REWARD],
        work[RADIUS],
        sign,
        True,
        valid,
        n_valid,
        work[H],
        work[W],
        work[ORDER],
        work[TMP],
        work[POLICY],
        TAU,
        tol,
        MAX_SWEEPS,
    )
    work[STATS][SWEEPS] += sweeps
    work[STATS][EPISODES] += 1.0
