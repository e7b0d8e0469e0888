"""Exact evaluation of a stationary policy: long-run distribution, gain, delay, power, bias.

A policy of the queue may have transient states and, for odd policies, several recurrent
classes (for example B=6, M=3, C=3 and c = 0,0,0,0,3,3,3 keeps {1,4}, {2,5} and {3,6} apart).
The long-run distribution is therefore the Cesaro limit from the start state: the stationary
distribution of each closed class, weighted by the probability of being absorbed in it.

Chains of at most :data:`DENSE_STATES` states are solved as dense arrays (LAPACK), larger ones
as sparse matrices (SuperLU): the same equations, the same checks; on a chain of 13 states the
sparse indexing cost ten times the solves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import breadth_first_order

from ..mdp import TabularMDP, checked_mdp
from .graph import closed_classes
from .result import Solution


@dataclass(frozen=True)
class ChainStructure:
    """Recurrent classes of a Markov chain.

    Attributes:
        classes: list of int arrays, the states of each closed communicating class.
        stationary: list of (len(class),) arrays, the stationary distribution on each class.
    """

    classes: list[np.ndarray]
    stationary: list[np.ndarray]

    @property
    def unichain(self) -> bool:
        """Whether the chain has a single closed class."""
        return len(self.classes) == 1


DENSE_STATES = 200  # chains this small are solved as dense arrays (see the module text)

Chain: TypeAlias = "sp.csr_matrix | np.ndarray"  # a transition matrix: sparse, or dense (small)


def _block(P: Chain, rows: np.ndarray, cols: np.ndarray) -> Chain:
    """``P[rows][:, cols]``: an array of a dense ``P``, CSR of a sparse one."""
    return P[np.ix_(rows, cols)] if isinstance(P, np.ndarray) else P[rows][:, cols].tocsr()


def _stationary(P: Chain) -> np.ndarray:
    """Stationary distribution of an irreducible chain.

    With ``pi[j] = 1`` for one state ``j`` the balance equations of the other states are the
    sparse system ``pi_rest (I - P_rest,rest) = P[j, rest]`` (nonsingular: the chain leaves
    ``rest`` for ``j``); then ``pi`` is normalised. (Replacing one balance equation by
    ``sum(pi) = 1`` instead adds a dense row, and the sparse LU fills in: 5-6x slower at
    B = 500.) ``j`` is state 0, unless its stationary mass is so small that the system is
    singular in floating point (a queue that drifts to the top: B=13, M=3, C=3,
    alpha=63/64 sending 1 packet) and the balance equations do not hold: then ``j`` is the
    state where a few hundred steps of the chain put the most mass.
    """
    n = P.shape[0]
    if n == 1:
        return np.ones(1)
    pi = _pinned(P, 0)
    if _balanced(P, pi):
        return pi
    guess = np.full(n, 1.0 / n)
    for _ in range(STATIONARY_STEPS):
        guess = P.T @ guess
    other = _pinned(P, int(np.argmax(guess)))
    return other if _balanced(P, other) or not np.all(np.isfinite(pi)) else pi


STATIONARY_STEPS = 500  # steps of the chain that locate its mass (fallback of _stationary)


def _pinned(P: Chain, j: int) -> np.ndarray:
    """:func:`_stationary` with ``pi[j] = 1`` (NaN where the solve is singular)."""
    n = P.shape[0]
    rest = np.flatnonzero(np.arange(n) != j)
    if isinstance(P, np.ndarray):
        x = _solve(np.eye(n - 1) - P[np.ix_(rest, rest)].T, P[j, rest])
    else:
        A = (sp.identity(n - 1, format="csr") - P[rest][:, rest]).T.tocsc()
        x = _solve(A, np.asarray(P[j, rest].todense()).ravel())
    pi = np.empty(n)
    pi[j], pi[rest] = 1.0, x
    if not np.all(np.isfinite(pi)):  # singular in floating point
        return np.full(n, np.nan)
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()


def _solve(A: Chain, b: np.ndarray) -> np.ndarray:
    """``A x = b``, dense or sparse; NaN where ``A`` is singular."""
    import warnings

    if isinstance(A, np.ndarray):
        try:
            return np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            return np.full(len(b), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", spla.MatrixRankWarning)
        return np.atleast_1d(np.asarray(spla.spsolve(A, b), dtype=float))


def _balanced(P: Chain, pi: np.ndarray, tol: float = 1e-9) -> bool:
    """Whether ``pi`` is a distribution with ``pi P = pi`` (L1, within ``tol``)."""
    return bool(np.all(np.isfinite(pi)) and np.abs(P.T @ pi - pi).sum() <= tol)


def chain_structure(P: sp.csr_matrix, dense: np.ndarray | None = None) -> ChainStructure:
    """Find the closed classes of a chain and their stationary distributions (``dense``:
    ``P`` as an array, for a small chain; made here when it is small and not given)."""
    classes = closed_classes(P)  # on the sparse graph: its edges are its stored entries
    if dense is None and P.shape[0] <= DENSE_STATES:
        dense = P.toarray()
    M: Chain = P if dense is None else dense
    return ChainStructure(classes, [_stationary(_block(M, cls, cls)) for cls in classes])


def _one_class(M: np.ndarray, start: int) -> np.ndarray | None:
    """The states of the chain's only closed class, where every state reaches ``start``
    (then ``start`` is in it, and it is what ``start`` reaches); None where some state does
    not, and the chain may have several."""
    from .averages import reached

    if not reached(np.ascontiguousarray(M.T), start).all():
        return None
    return np.flatnonzero(reached(np.ascontiguousarray(M), start))


CLOSURE_STATES = 64  # chains this small find their classes by a dense transitive closure


def closure(M: np.ndarray) -> np.ndarray:
    """Which state reaches which (reflexive): the boolean (S, S) closure of ``M > 0``."""
    R = ((M > 0) | np.eye(M.shape[0], dtype=bool)).astype(np.float32)
    while True:
        step = (R @ R) > 0  # paths of up to twice the length
        if np.array_equal(step, R > 0):
            return step
        R = step.astype(np.float32)


def dense_classes(R: np.ndarray) -> list[np.ndarray]:
    """The closed classes of a chain from its closure ``R``: a state is recurrent when
    every state it reaches reaches it back, and its class is what it reaches."""
    left = ~(R & ~R.T).any(axis=1)
    classes = []
    while left.any():
        members = R[int(np.argmax(left))]
        classes.append(np.flatnonzero(members))
        left &= ~members
    return classes


def long_run_distribution(P: Chain, start: int) -> tuple[np.ndarray, ChainStructure]:
    """Cesaro-limit state distribution of the chain started in ``start``: (S,).

    ``P`` sparse, or a dense array of at most :data:`DENSE_STATES` states. A small chain
    whose states all reach ``start`` has one closed class, found without a graph; one of at
    most :data:`CLOSURE_STATES` finds its classes by its closure."""
    n = P.shape[0]
    if n > DENSE_STATES:
        return _long_run(P, P, start)
    M = P if isinstance(P, np.ndarray) else P.toarray()
    if n <= CLOSURE_STATES:
        R = closure(M)
        classes, reach = dense_classes(R), R[start]
    else:
        cls = _one_class(M, start)
        if cls is None:
            return _long_run(sp.csr_matrix(M) if isinstance(P, np.ndarray) else P, M, start)
        classes, reach = [cls], None
    structure = ChainStructure(classes, [_stationary(_block(M, c, c)) for c in classes])
    return _absorbed(M, start, structure, reach), structure


def _long_run(P: sp.csr_matrix, M: Chain, start: int) -> tuple[np.ndarray, ChainStructure]:
    """:func:`long_run_distribution` by the sparse graph of ``P`` (``M``: ``P`` as an
    array, for a small chain)."""
    structure = chain_structure(P, M if isinstance(M, np.ndarray) else None)
    reach = np.zeros(P.shape[0], dtype=bool)
    reach[breadth_first_order(P, start, directed=True, return_predecessors=False)] = True
    return _absorbed(M, start, structure, reach), structure


def _absorbed(
    M: Chain, start: int, structure: ChainStructure, reach: np.ndarray | None
) -> np.ndarray:
    """The long-run distribution from ``start``: its class's stationary law, or each
    reachable class's weighted by the chance of being absorbed in it (``reach``: the states
    ``start`` reaches; None only where ``start`` is recurrent)."""
    n = M.shape[0]
    dist = np.zeros(n)
    for cls, stationary in zip(structure.classes, structure.stationary, strict=True):
        if np.any(cls == start):
            dist[cls] = stationary
            return dist
    assert reach is not None, "a transient start needs the states it reaches"
    closed = np.zeros(n, dtype=bool)
    for cls in structure.classes:
        closed[cls] = True
    transient = np.flatnonzero(reach & ~closed)
    pos = {int(s): i for i, s in enumerate(transient)}
    e = np.zeros(len(transient))
    e[pos[start]] = 1.0
    # Expected visits to transient states from `start`: x (I - P_tt) = e_start.
    if isinstance(M, np.ndarray):
        visits = _solve(np.eye(len(transient)) - M[np.ix_(transient, transient)].T, e)
    else:
        system = (sp.identity(len(transient), format="csc") - M[transient][:, transient]).tocsc()
        visits = np.atleast_1d(spla.spsolve(system.T.tocsc(), e))
    for k, cls in enumerate(structure.classes):
        if not reach[cls[0]]:
            continue
        into = np.asarray(_block(M, transient, cls).sum(axis=1)).ravel()
        weight = float(visits @ into)
        dist[cls] += weight * structure.stationary[k]
    return dist / dist.sum()


def poisson_matrix(P: sp.csr_matrix, reference: int) -> sp.csc_matrix:
    """The matrix of the unichain Poisson system ``g + h = r + P h``, ``h[reference] = 0``,
    in the unknowns ``h`` with ``h[reference]`` replaced by ``g``: the column of
    ``h[reference]`` becomes the column of ``g``, which keeps the system square and sparse."""
    n = P.shape[0]
    coo = P.tocoo()
    keep = coo.col != reference
    rows = np.concatenate([np.arange(n), coo.row[keep], np.arange(n)])
    cols = np.concatenate([np.arange(n), coo.col[keep], np.full(n, reference)])
    vals = np.concatenate(
        [np.where(np.arange(n) == reference, 0.0, 1.0), -coo.data[keep], np.ones(n)]
    )
    return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))


def poisson_bias(P: Chain, r: np.ndarray, reference: int) -> tuple[float, np.ndarray]:
    """Gain and bias of a unichain policy: ``g + h = r + P h`` with ``h[reference] = 0``
    (:func:`poisson_matrix`; a chain of at most :data:`DENSE_STATES` states as a dense
    array, NaN where the system is singular, as the sparse solve gives)."""
    n = P.shape[0]
    if n <= DENSE_STATES:
        A = np.eye(n) - (P if isinstance(P, np.ndarray) else P.toarray())
        A[:, reference] = 1.0  # the column of h[reference] is the gain's
        x = _solve(A, np.asarray(r, dtype=float))
    else:
        x = spla.spsolve(poisson_matrix(P, reference), r)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    gain = float(x[reference])
    bias = x.copy()
    bias[reference] = 0.0
    return gain, bias


def long_run_averages(mdp: TabularMDP, pi: np.ndarray, values: np.ndarray) -> np.ndarray | None:
    """The long-run averages of the (S, A) policy ``pi`` for each (S, A) table of
    ``values`` ((V, S, A)), in one compiled call (:func:`.averages.chain_scores`), where
    ``mdp`` has at most :data:`CLOSURE_STATES` states and the stationary laws balance; None
    otherwise (then :func:`evaluate` it). What :func:`evaluate` gives, to rounding."""
    if mdp.n_states > CLOSURE_STATES:
        return None
    from .averages import chain_scores

    try:
        ok, out = chain_scores(pi, mdp.next_state, mdp.next_prob, values, mdp.start_state)
    except np.linalg.LinAlgError:  # a singular pinned system: the full evaluation decides
        return None
    return out if ok else None


def warm_averages() -> None:
    """Compile (or read from Numba's cache) the kernel of :func:`long_run_averages`, in
    this process, so that the workers forked after it inherit it."""
    mdp = TabularMDP(
        valid=np.ones((2, 1), dtype=bool),
        next_state=np.array([[[1]], [[0]]]),
        next_prob=np.ones((2, 1, 1)),
        delay=np.zeros(2),
        power=np.zeros((2, 1)),
        drops=np.zeros((2, 1, 1)),
    )
    long_run_averages(mdp, np.ones((2, 1)), np.zeros((1, 2, 1)))


def evaluate(
    mdp: TabularMDP,
    policy: np.ndarray,
    *,
    reference: int = 0,
    method: str = "evaluate",
    bias: bool = True,
    **fields: object,
) -> Solution:
    """Exact long-run figures of a stationary policy started from ``mdp.start_state``.

    Args:
        mdp: the system.
        policy: (S,) deterministic actions or (S, A) probabilities.
        reference: state whose bias is pinned to 0.
        method: passed on to the :class:`Solution` (solvers use this).
        fields: passed on to the :class:`Solution` (solvers use this).
        bias: False skips the bias (one sparse solve fewer; ``bias`` is then None).

    Returns:
        A :class:`Solution`; ``bias`` is None when the policy has several recurrent classes.

    Example:
        >>> from qgreedyucb import QueueSystem
        >>> mdp = QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4).mdp()
        >>> round(evaluate(mdp, [0, 1, 2, 2, 2, 2, 3]).gain, 6)
        -3.900885
    """
    mdp = checked_mdp(mdp)
    reference = mdp.check_state("reference", reference)
    pi = mdp.policy_matrix(policy)
    # a deterministic policy's matrix is built from its own pairs (the same matrix, faster);
    # a small one as a dense array
    P = mdp.transition_matrix(
        policy if np.ndim(policy) == 1 else pi, dense=mdp.n_states <= DENSE_STATES
    )
    return evaluated(mdp, pi, P, None, reference=reference, method=method, bias=bias, **fields)


def evaluated(
    mdp: TabularMDP,
    pi: np.ndarray,
    P: Chain,
    known_bias: np.ndarray | None,
    *,
    reference: int,
    method: str,
    bias: bool = True,
    **fields: object,
) -> Solution:
    """:func:`evaluate` of the (S, A) policy ``pi`` whose transition matrix ``P`` the caller
    has built (and, with ``known_bias``, whose unichain bias at ``reference`` it has solved:
    policy iteration's last evaluation), so neither is computed again."""
    dist, structure = long_run_distribution(P, mdp.start_state)
    reward = (pi * mdp.reward).sum(axis=1)
    delay = float(dist @ mdp.delay)
    power = float(dist @ (pi * mdp.power).sum(axis=1))
    drops = float(dist @ (pi * mdp.expected_drops()).sum(axis=1))
    gain = float(dist @ reward)
    h = None
    if bias and structure.unichain:
        h = known_bias if known_bias is not None else poisson_bias(P, reward, reference)[1]
    values: dict[str, object] = {"bias": h}
    values.update(fields)
    return Solution(
        gain=gain,
        delay=delay,
        power=power,
        drops=drops,
        cost=delay + mdp.drop_penalty * drops,
        policy=pi,
        distribution=dist,
        method=method,
        **values,  # type: ignore[arg-type]
    )
