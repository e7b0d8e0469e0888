"""Policy iteration for the average-reward problem P2 (Howard; Puterman 1994, Sec. 8.6)."""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import QGreedyUCBWarning
from ..mdp import TabularMDP, checked_mdp
from .evaluate import (
    CLOSURE_STATES,
    chain_structure,
    closure,
    dense_classes,
    evaluate,
    evaluated,
    poisson_bias,
)
from .graph import NotCommunicating, closed_classes, route_to
from .lp import LinearProgramFailed, occupation_program
from .result import Solution


def initial_policy(mdp: TabularMDP) -> np.ndarray:
    """Send as much as allowed in every state: a unichain start that empties the queue."""
    return np.where(mdp.valid, np.arange(mdp.n_actions)[None, :], -1).max(axis=1)


def _not_communicating(mdp: TabularMDP, policy: np.ndarray, reference: int) -> Solution:
    """P2 of an MDP that is not communicating, by the occupation LP over the states reachable
    from the start (exact for the gain from the start state), checked as every answer is:
    its policy's exact gain equals the LP's objective."""
    from .check import close

    message = "policy iteration: the MDP is not communicating; solved by the linear program"
    try:
        answer = occupation_program(mdp)
    except LinearProgramFailed as failed:
        message += f", which failed ({failed}); the answer is the last policy, not optimal"
        warnings.warn(message, QGreedyUCBWarning, stacklevel=3)
        return evaluate(
            mdp, policy, reference=reference, method="pi", converged=False, message=message
        )
    sol = evaluate(
        mdp,
        answer.policy,
        reference=reference,
        method="pi",
        iterations=answer.iterations,
        message=f"{message}. {answer.message}",
    )
    if close(sol.gain, answer.objective):
        return sol
    message += f": its policy's exact gain {sol.gain!r} is not its objective {answer.objective!r}"
    warnings.warn(message, QGreedyUCBWarning, stacklevel=3)
    return replace(sol, converged=False, message=message)


def policy_iteration(
    mdp: TabularMDP,
    *,
    initial: np.ndarray | None = None,
    reference: int = 0,
    max_iter: int = 1000,
    tol: float = 1e-10,
) -> Solution:
    """Solve P2 (maximise average reward) by policy iteration with sparse linear solves.

    Each evaluation solves ``g + h = r_pi + P_pi h`` with ``h[reference] = 0`` (sparse LU);
    each improvement takes ``argmax_a R(s,a) + sum P h`` and keeps the current action unless
    another beats it by more than ``tol`` (relative), so the iteration cannot cycle on ties.
    If an improvement yields a policy with several recurrent classes, the best class is kept
    and every other state is routed to it (its gain is at least as good). An MDP in which
    that is impossible (alpha = 1 with C = M: the queue can never shrink) is not
    communicating; it is handed to the linear program over the states reachable from the
    start, which is exact for the gain from the start state, and the message says so.

    Args:
        mdp: the system.
        initial: (S,) starting policy; default sends as much as allowed.
        reference: state whose bias is 0.
        max_iter: iteration limit; reaching it gives ``converged=False`` and a warning.
        tol: relative tolerance of the improvement test.

    Returns:
        A deterministic optimal :class:`Solution` (method ``"pi"``).
    """
    mdp = checked_mdp(mdp)
    reference = mdp.check_state("reference", reference)
    policy = initial_policy(mdp) if initial is None else np.asarray(initial, dtype=np.int64)
    mdp.policy_matrix(policy)  # validates
    rows = np.arange(mdp.n_states)
    dense = mdp.n_states <= CLOSURE_STATES  # a small chain as an array, its classes by closure
    converged = False
    iterations = 0
    for iterations in range(1, max_iter + 1):
        P = mdp.transition_matrix(policy, dense=dense)
        if _classes(P) > 1:
            try:
                policy, P = _one_class(mdp, policy, P)
            except NotCommunicating:
                return _not_communicating(mdp, policy, reference)
        _gain, bias = poisson_bias(P, mdp.reward[rows, policy], reference)
        improved = _improvement(mdp, policy, bias, tol)
        if improved is None:
            converged = True
            break
        policy = improved
    return _result(mdp, policy, P, bias, reference, converged, iterations, max_iter)


def _result(
    mdp: TabularMDP,
    policy: np.ndarray,
    P: Any,
    bias: np.ndarray,
    reference: int,
    converged: bool,
    iterations: int,
    max_iter: int,
) -> Solution:
    """Policy iteration's answer: the last evaluated policy (its matrix and bias are
    known), or the last policy evaluated again with a warning when ``max_iter`` ran out."""
    message = f"policy iteration: {iterations} iterations"
    if converged:
        return evaluated(
            mdp,
            mdp.policy_matrix(policy),
            P,
            bias,
            reference=reference,
            method="pi",
            converged=converged,
            iterations=iterations,
            message=message,
        )
    message += f"; stopped at max_iter={max_iter} before the policy was stable"
    warnings.warn(message, QGreedyUCBWarning, stacklevel=3)
    return evaluate(
        mdp,
        policy,
        reference=reference,
        method="pi",
        converged=converged,
        iterations=iterations,
        message=message,
    )


def _classes(P: Any) -> int:
    """How many closed classes the chain ``P`` has (dense: by its closure)."""
    if isinstance(P, np.ndarray):
        return len(dense_classes(closure(P)))
    return len(closed_classes(P))


def _one_class(mdp: TabularMDP, policy: np.ndarray, P: Any) -> tuple[np.ndarray, Any]:
    """A policy with several recurrent classes: the best class kept, every other state
    routed to it (its gain is at least as good), and its transition matrix (as ``P`` is,
    dense or sparse). Raises :class:`NotCommunicating` where no routing exists."""
    dense = isinstance(P, np.ndarray)
    structure = chain_structure(sp.csr_matrix(P) if dense else P, P if dense else None)
    gains = [
        float(pi_k @ mdp.reward[cls, policy[cls]])
        for cls, pi_k in zip(structure.classes, structure.stationary, strict=True)
    ]
    best = structure.classes[int(np.argmax(gains))]
    policy = route_to(mdp, policy, best)
    return policy, mdp.transition_matrix(policy, dense=dense)


def _improvement(
    mdp: TabularMDP, policy: np.ndarray, bias: np.ndarray, tol: float
) -> np.ndarray | None:
    """The improved policy (each state keeps its action unless another beats it by more
    than ``tol``, relative), or None when no state improves."""
    rows = np.arange(mdp.n_states)
    q = np.where(mdp.valid, mdp.reward + mdp.expected(bias), -np.inf)
    best_value = q.max(axis=1)
    current = q[rows, policy]
    slack = tol * (1.0 + np.abs(best_value))
    improve = current < best_value - slack
    if not improve.any():
        return None
    return np.where(improve, q.argmax(axis=1), policy)
