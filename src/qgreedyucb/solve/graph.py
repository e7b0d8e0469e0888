"""Graph helpers over an MDP's transitions: closed classes, reachability, routing.

The lowest layer of the solvers: :mod:`.evaluate`, :mod:`.pi` and :mod:`.lp` all use these,
and this module uses none of them, so the dependencies run one way.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

from ..mdp import TabularMDP


def closed_classes(P: sp.csr_matrix) -> list[np.ndarray]:
    """The closed communicating classes of a chain (strongly connected, nothing leaves)."""
    n_comp, labels = connected_components(P, directed=True, connection="strong")
    P = P.tocsr()  # (itself if CSR) its rows from indptr: tocoo costs more
    row = np.repeat(np.arange(P.shape[0]), np.diff(P.indptr))
    leaving = labels[row] != labels[P.indices]
    open_comp = np.zeros(n_comp, dtype=bool)
    open_comp[labels[row[leaving]]] = True
    return [np.flatnonzero(labels == comp) for comp in np.flatnonzero(~open_comp)]


class NotCommunicating(Exception):
    """Some state cannot reach the target set under any policy."""


def route_to(
    mdp: TabularMDP, policy: np.ndarray, target: np.ndarray, *, strict: bool = True
) -> np.ndarray:
    """Keep ``policy`` on ``target`` states and send every other state towards them.

    States outside ``target`` get, layer by layer, an action with a successor already routed,
    so the chain reaches ``target`` with probability 1 from anywhere. That needs every state to
    reach ``target`` under some policy (true of every queue with alpha < 1: sending the most
    possible empties it); with ``strict=False`` the states that cannot keep their actions.

    Args:
        policy: (S,) deterministic actions.
        target: states to keep (a closed set of ``policy``).
        strict: raise :class:`NotCommunicating` when some state cannot reach ``target``.
    """
    out = np.array(policy, dtype=np.int64)
    done = np.zeros(mdp.n_states, dtype=bool)
    done[target] = True
    while not done.all():
        reaches = (mdp.next_prob > 0) & done[mdp.next_state]
        ok = mdp.valid & reaches.any(axis=2) & ~done[:, None]
        states = np.flatnonzero(ok.any(axis=1))
        if states.size == 0:
            if strict:
                raise NotCommunicating("route_to: some states cannot reach the target set")
            break
        # Lowest valid action that reaches: a fixed, documented choice.
        out[states] = ok[states].argmax(axis=1)
        done[states] = True
    return out


def reachable_states(mdp: TabularMDP) -> np.ndarray:
    """Mask (S,) of the states some policy reaches from the start state."""
    S = mdp.n_states
    edges = mdp.valid[:, :, None] & (mdp.next_prob > 0)
    rows = np.broadcast_to(np.arange(S)[:, None, None], edges.shape)[edges]
    graph = sp.csr_matrix((np.ones(len(rows)), (rows, mdp.next_state[edges])), shape=(S, S))
    mask = np.zeros(S, dtype=bool)
    mask[breadth_first_order(graph, mdp.start_state, return_predecessors=False)] = True
    return mask
