"""Compiled passes over a system's pairs for the trade-off curve's solvers.

- :func:`settle`, Gauss-Seidel sweeps over the states a policy leaves, a start for the
  search's policy iteration. Once a policy's point has settled, policy iteration on a large
  queue spends its iterations on the states the policy never returns to (or visits with a
  mass no figure can see, 1e-100 and below): each reads the biases of states whose actions
  are still changing, so the front of the changes moves a few states an iteration (about 3
  at B = 10,000, C = 50: hundreds of sparse LUs a solve). With the gain and the other
  states' biases fixed, their optimal biases solve a shortest-path problem; value iteration
  sweeping them in index order, then back, carries each new bias to the states that read it
  within the same sweep. The sweeps only propose actions: policy iteration evaluates the
  policy they give exactly and tests it as any other, so its answer is unchanged (what a
  sweep gets wrong, the next improvement step corrects).
- :func:`next_switch`, the corner walk's step: the least lambda at which some state's other
  action ties with its own, and the actions that switch there, in one pass (the walk makes
  one a step, tens of thousands at B = 10,000).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _sweep_once(
    states: np.ndarray,
    step: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    gain: float,
    h: np.ndarray,
) -> float:
    """One pass of ``h[s] = min_a (step[s, a] - gain + E h(next))`` over ``states`` in
    order, each state's own successor solved for (a self-loop of probability p divides by
    1 - p); the largest change, relative."""
    # unsigned indices and no test of a slot's probability, as in _improve (h is finite)
    worst = 0.0
    n_actions, n_next = step.shape[1], next_state.shape[2]
    for s in states:
        row = np.uintp(s)
        best = np.inf
        for a in range(n_actions):
            col = np.uintp(a)
            c = step[row, col]
            if c == np.inf:
                continue
            stay = 0.0
            rest = c - gain
            for k in range(n_next):
                slot = np.uintp(k)
                p = next_prob[row, col, slot]
                t = next_state[row, col, slot]
                if t == s:
                    stay += p
                else:
                    rest += p * h[np.uintp(t)]
            if stay >= 1.0 - 1e-12:
                continue  # loops on s alone: its cost is the gain's business, not a bias
            v = rest / (1.0 - stay)
            if v < best:
                best = v
        if best < np.inf:
            change = abs(best - h[row]) / (1.0 + abs(best))
            if change > worst:
                worst = change
            h[row] = best
    return worst


def settle(
    step: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    gain: float,
    h: np.ndarray,
    fixed: np.ndarray,
    *,
    sweeps: int = 4,
    tol: float = 1e-13,
) -> np.ndarray:
    """The biases of the states outside ``fixed`` by value iteration with the gain and
    the ``fixed`` states' biases kept: sweeps up and down the state index until no bias
    moves by more than ``tol`` (relative) or ``sweeps`` passes. Returns the new (S,) biases
    (``h`` is not changed)."""
    out = np.array(h, dtype=np.float64)
    if not np.isfinite(out).all():
        raise ValueError("settle: the biases h must be finite")
    free = np.flatnonzero(~fixed).astype(np.int64)
    if free.size == 0:
        return out
    down = free[::-1].copy()
    for i in range(sweeps):
        if _sweep_once(free if i % 2 == 0 else down, step, next_state, next_prob, gain, out) <= tol:
            break
    return out


@njit(inline="always")
def _to_go(
    s: int,
    a: int,
    h_cost: np.ndarray,
    h_power: np.ndarray,
    cost_pair: np.ndarray,
    power: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
) -> tuple[float, float]:
    """A pair's cost-to-go and power-to-go: its cost plus the expected next bias (summed
    over the successors first, as ``TabularMDP.expected``)."""
    e_cost = 0.0
    e_power = 0.0
    for k in range(next_state.shape[2]):
        e_cost += next_prob[s, a, k] * h_cost[next_state[s, a, k]]
        e_power += next_prob[s, a, k] * h_power[next_state[s, a, k]]
    return cost_pair[s, a] + e_cost, power[s, a] + e_power


@njit(cache=True)
def _crossings(
    policy: np.ndarray,
    h_cost: np.ndarray,
    h_power: np.ndarray,
    cost_pair: np.ndarray,
    power: np.ndarray,
    valid: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    lam: float,
    tol: float,
    out: np.ndarray,
) -> tuple[float, bool]:
    """For each state, its own action's cost-to-go and power-to-go, and the lambda at which
    each other action ties with it (``out[s, a]``, inf where none lies ahead); the least
    such lambda and whether some crossing lies below ``lam`` (the policy was not optimal
    there)."""
    S, A = valid.shape
    least = np.inf
    behind = False
    for s in range(S):
        own = policy[s]
        a_own, b_own = _to_go(s, own, h_cost, h_power, cost_pair, power, next_state, next_prob)
        for a in range(A):
            out[s, a] = np.inf
            if not valid[s, a]:
                continue
            a_val, b_val = _to_go(s, a, h_cost, h_power, cost_pair, power, next_state, next_prob)
            beta = b_own - b_val
            if not beta > tol * (1.0 + abs(b_own)):
                continue
            cross = -(a_own - a_val) / beta
            if cross < lam - tol * (1.0 + lam) * 1e3:
                behind = True
            cross = max(cross, lam)
            out[s, a] = cross
            if cross < least:
                least = cross
    return least, behind


@njit(cache=True)
def _ties(
    policy: np.ndarray,
    h_cost: np.ndarray,
    h_power: np.ndarray,
    cost_pair: np.ndarray,
    power: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    cross: np.ndarray,
    nxt: float,
    lam: float,
    tol: float,
) -> np.ndarray:
    """The switches at ``nxt``: in each state whose crossing ties with it, the tied action
    whose power-to-go falls fastest (the one optimal just above ``nxt``; the lowest on
    ties); -1 elsewhere."""
    S, A = cross.shape
    pick = np.full(S, -1, dtype=np.int64)
    near = nxt + tol * (1.0 + nxt)
    for s in range(S):
        best = -np.inf
        for a in range(A):
            if not cross[s, a] <= near:
                continue
            own = policy[s]
            a_own, b_own = _to_go(s, own, h_cost, h_power, cost_pair, power, next_state, next_prob)
            a_val, b_val = _to_go(s, a, h_cost, h_power, cost_pair, power, next_state, next_prob)
            alpha, beta = a_own - a_val, b_own - b_val
            scale = 1.0 + abs(a_own) + lam * abs(b_own)
            if alpha + nxt * beta >= -tol * scale and beta > best:
                best = beta
                pick[s] = a
    return pick


def next_switch(
    policy: np.ndarray,
    h_cost: np.ndarray,
    h_power: np.ndarray,
    cost_pair: np.ndarray,
    power: np.ndarray,
    valid: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    lam: float,
    tol: float,
) -> tuple[float, np.ndarray, bool]:
    """The walk's next lambda from ``policy`` at ``lam`` (inf at the least-power end), the
    action each state switches to there (-1: none), and whether some crossing lies below
    ``lam`` (the policy was not optimal there)."""
    cross = np.empty(valid.shape)
    to_go = (h_cost, h_power, cost_pair, power)
    least, behind = _crossings(policy, *to_go, valid, next_state, next_prob, lam, tol, cross)
    if behind or not least < np.inf:
        return least, np.empty(0, dtype=np.int64), behind
    pick = _ties(policy, *to_go, next_state, next_prob, cross, least, lam, tol)
    return least, pick, behind


@njit(cache=True)
def all_reach(
    next_state: np.ndarray,
    next_prob: np.ndarray,
    policy: np.ndarray,
    target: int,
    passes: int = 8,
) -> bool:
    """Whether every state reaches ``target`` under ``policy`` (then its chain has one
    closed class, the one holding ``target``), found by at most ``passes`` sweeps up and down
    the states; False where that is not shown in so many (the caller finds the classes).
    A queue that serves as it may reaches the empty state in one sweep up."""
    S, K = next_state.shape[0], next_state.shape[2]
    reach = np.zeros(S, dtype=np.bool_)
    reach[target] = True
    left = S - 1
    for i in range(passes):
        moved = False
        for j in range(S):
            s = j if i % 2 == 0 else S - 1 - j
            if reach[s]:
                continue
            a = policy[s]
            for k in range(K):
                if next_prob[s, a, k] > 0.0 and reach[next_state[s, a, k]]:
                    reach[s] = True
                    left -= 1
                    moved = True
                    break
        if left == 0:
            return True
        if not moved:
            return False
    return False


@njit(cache=True)
def _improve(
    step: np.ndarray,
    group: np.ndarray,
    group_next: np.ndarray,
    group_prob: np.ndarray,
    h: np.ndarray,
    policy: np.ndarray,
    tol: float,
    improve: np.ndarray,
    best: np.ndarray,
    expected: np.ndarray,
) -> None:
    """The improvement pass: each group's expected next bias summed once (slot by slot;
    unsigned indices and no test of a slot's probability: ``h`` is finite, so a padded
    slot's 0 * h adds nothing), then each pair's value its step cost plus its group's."""
    G, K = group_next.shape
    for g in range(G):
        e = 0.0
        for k in range(K):
            e += group_prob[g, k] * h[np.uintp(group_next[g, k])]
        expected[g] = e
    S, A = step.shape
    for s in range(S):
        row = np.uintp(s)
        least = np.inf
        arg = -1
        own = np.inf
        mine = policy[row]
        for a in range(A):
            col = np.uintp(a)
            c = step[row, col]
            if c == np.inf:
                continue
            v = c + expected[np.uintp(group[row, col])]
            if v < least:
                least = v
                arg = a
            if a == mine:
                own = v
        improve[s] = own > least + tol * (1.0 + abs(least))
        best[s] = arg


class SuccessorGroups:
    """The valid pairs grouped by their successor row (states and probabilities, bit for bit):
    in a queue the pairs with the same post-decision level ``q - a`` share one, so an
    improvement pass reads a group index a pair instead of its K successors and
    probabilities (a third of the memory at B = 10^4, C = 50), and sums each group's expected
    next bias once. ``group`` is (S, A) int32 (0 on invalid pairs), ``next_state`` and
    ``next_prob`` (G, K)."""

    def __init__(self, next_state: np.ndarray, next_prob: np.ndarray, valid: np.ndarray) -> None:
        S, A, K = next_state.shape
        pairs = np.flatnonzero(valid.ravel())
        ns = next_state.reshape(-1, K)[pairs].astype(np.int64)
        prob = np.ascontiguousarray(next_prob.reshape(-1, K)[pairs])
        keys = np.concatenate([ns, prob.view(np.int64)], axis=1)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        self.group = np.zeros(S * A, dtype=np.int32)
        self.group[pairs] = inverse.ravel()
        self.group = self.group.reshape(S, A)
        self.next_state = np.ascontiguousarray(ns[first])
        self.next_prob = np.ascontiguousarray(prob[first])
        self.expected = np.empty(len(first))


def improvement(
    step: np.ndarray,
    groups: SuccessorGroups,
    h: np.ndarray,
    policy: np.ndarray,
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Policy iteration's improvement test in one pass over the pairs: where some action
    beats ``policy``'s by more than ``tol`` (relative) in ``step[s, a] + E h(next)``
    (``step`` inf on invalid pairs), and each state's best action (the lowest on ties). The
    successors are read by ``groups`` (:class:`SuccessorGroups`). ``h`` must be finite (a
    ValueError otherwise)."""
    if not np.isfinite(h).all():
        raise ValueError("improvement: the biases h must be finite")
    improve = np.empty(step.shape[0], dtype=np.bool_)
    best = np.empty(step.shape[0], dtype=np.int64)
    _improve(
        step,
        groups.group,
        groups.next_state,
        groups.next_prob,
        h,
        policy,
        tol,
        improve,
        best,
        groups.expected,
    )
    return improve, best
