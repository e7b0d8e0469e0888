"""The long-run averages of a policy on a small chain in one compiled call: what a
learner's run scores every policy it records by (:func:`.evaluate.long_run_averages`), with
exact evaluation's equations on a dense chain (:mod:`.evaluate` is the reference and decides
where a stationary law does not balance).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def chain_scores(
    pi: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    values: np.ndarray,
    start: int,
) -> tuple[bool, np.ndarray]:
    """The long-run averages of the (S, A) policy ``pi``: for each (S, A) table of
    ``values`` (a (V, S, A) array), the policy's table ``sum_a pi[s, a] values[v, s, a]``
    averaged over its long-run distribution from ``start``, as :func:`.evaluate.evaluate`
    gives them (the same equations: each closed class's stationary law pinned at its first
    state, a transient start's absorption by its expected visits). ``(False, ...)`` where a
    law does not balance to 1e-9 (L1), for the caller to evaluate in full."""
    P = _chain(pi, next_state, next_prob)
    out = np.zeros(values.shape[0])
    ok, dist = _long_run_law(P, start)
    if not ok:
        return False, out
    for v in range(values.shape[0]):
        total = 0.0
        for s in range(P.shape[0]):
            if dist[s] != 0.0:
                row = 0.0
                for a in range(pi.shape[1]):
                    if pi[s, a] != 0.0:
                        row += pi[s, a] * values[v, s, a]
                total += dist[s] * row
        out[v] = total
    return True, out


@njit(cache=True)
def _long_run_law(P: np.ndarray, start: int) -> tuple[bool, np.ndarray]:
    """The Cesaro limit of ``P`` from ``start`` (:func:`.evaluate.long_run_distribution`):
    its class's stationary law when ``start`` is recurrent, else each class it reaches
    weighted by the chance of being absorbed in it."""
    S = P.shape[0]
    dist = np.zeros(S)
    ahead = reached(P, start)
    PT = P.T.copy()
    recurrent = np.zeros(S, dtype=np.bool_)  # every state it reaches reaches it back
    for j in range(S):
        if ahead[j]:
            recurrent[j] = reached(PT, j)[reached(P, j)].all()
    if recurrent[start]:
        cls = np.flatnonzero(ahead)
        ok, law = _pinned_law(P, cls)
        dist[cls] = law
        return ok, dist
    transient = np.flatnonzero(ahead & ~recurrent)
    m = transient.shape[0]
    A = np.eye(m)  # (I - P_tt)^T x = e_start: expected visits to the transient states
    e = np.zeros(m)
    for i in range(m):
        if transient[i] == start:
            e[i] = 1.0
        for j in range(m):
            A[j, i] -= P[transient[i], transient[j]]
    visits = np.linalg.solve(A, e)
    left = recurrent.copy()
    for first in range(S):
        if left[first]:
            cls = np.flatnonzero(reached(P, first))
            left[cls] = False
            ok, law = _pinned_law(P, cls)
            if not ok:
                return False, dist
            weight = 0.0
            for i in range(m):
                into = 0.0
                for c in cls:
                    into += P[transient[i], c]
                weight += visits[i] * into
            dist[cls] += weight * law
    return True, dist / dist.sum()


@njit(cache=True)
def _chain(pi: np.ndarray, next_state: np.ndarray, next_prob: np.ndarray) -> np.ndarray:
    """The dense (S, S) transition matrix of the (S, A) policy ``pi``."""
    S, A, K = next_state.shape
    P = np.zeros((S, S))
    for s in range(S):
        for a in range(A):
            if pi[s, a] != 0.0:
                for k in range(K):
                    P[s, next_state[s, a, k]] += pi[s, a] * next_prob[s, a, k]
    return P


@njit(cache=True)
def reached(P: np.ndarray, start: int) -> np.ndarray:
    """The states the dense chain ``P`` (C-contiguous) reaches from ``start`` (sweeps until
    nothing is added)."""
    S = P.shape[0]
    seen = np.zeros(S, dtype=np.bool_)
    seen[start] = True
    grown = True
    while grown:
        grown = False
        for s in range(S):
            if seen[s]:
                for j in range(S):
                    if P[s, j] > 0.0 and not seen[j]:
                        seen[j] = True
                        grown = True
    return seen


@njit(cache=True)
def _pinned_law(P: np.ndarray, cls: np.ndarray) -> tuple[bool, np.ndarray]:
    """The stationary law of ``P`` on the closed class ``cls`` with its first state pinned
    (the equations of :func:`.evaluate._pinned`), and whether it balances to 1e-9 (L1)."""
    n = cls.shape[0]
    law = np.zeros(n)
    law[0] = 1.0
    if n > 1:
        M = np.eye(n - 1)  # (I - P_rest,rest)^T
        b = np.zeros(n - 1)
        for i in range(1, n):
            b[i - 1] = P[cls[0], cls[i]]
            for j in range(1, n):
                M[j - 1, i - 1] -= P[cls[i], cls[j]]
        x = np.linalg.solve(M, b)  # raises on a singular system: the caller evaluates
        if not np.all(np.isfinite(x)):
            return False, law
        for i in range(1, n):
            law[i] = max(x[i - 1], 0.0)
        law /= law.sum()
    gap = 0.0
    for j in range(n):
        flow = 0.0
        for i in range(n):
            flow += law[i] * P[cls[i], cls[j]]
        gap += abs(flow - law[j])
    return gap <= 1e-9, law
