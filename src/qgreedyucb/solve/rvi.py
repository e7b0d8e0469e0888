"""Relative value iteration for the average-reward problem P2 (Puterman 1994, Sec. 8.5.5)."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from ..mdp import TabularMDP, checked_mdp
from .check import check_p2
from .evaluate import evaluate
from .result import Solution


def relative_value_iteration(
    mdp: TabularMDP,
    *,
    reference: int = 0,
    tau: float = 0.5,
    tol: float = 1e-11,
    max_iter: int = 100_000,
) -> Solution:
    """Solve P2 by relative value iteration with the aperiodicity transform.

    Iterates ``w = max_a [R(s,a) + tau * sum_s' P h(s') + (1 - tau) h(s)]``, ``h = w - w[ref]``
    (the lazy chain ``tau P + (1 - tau) I`` has the same gain and optimal policies and is
    aperiodic). Stops when the span of ``w - h`` is below ``tol * (1 + |gain|)``; the span
    brackets the optimal gain: ``min(w - h) <= g* <= max(w - h)``.

    Args:
        mdp: the system.
        reference: state pinned to 0.
        tau: weight of the original chain, in (0, 1].
        tol: relative span tolerance.
        max_iter: iteration limit; reaching it gives ``converged=False`` and a warning.

    Returns:
        The greedy policy of the final values, exactly evaluated (method ``"rvi"``); the
        message gives the bracket on g*. ``converged`` is True when the span fell below
        ``tol`` and the policy passed the check (:func:`.check.check_p2`: its exact gain in
        the bracket, and no better action on its own bias).
    """
    mdp = checked_mdp(mdp)
    if not 0.0 < tau <= 1.0:
        raise QGreedyUCBError(f"tau={tau!r}: must lie in (0, 1]")
    reference = mdp.check_state("reference", reference)
    reward = np.where(mdp.valid, mdp.reward, -np.inf)
    h, lower, upper, iterations, converged = _iterate(mdp, reward, reference, tau, tol, max_iter)
    # h is the lazy chain's bias; the original chain's is tau * h, hence this greedy step.
    policy = mdp.greedy(reward + tau * mdp.expected(h))
    message = f"relative value iteration: {iterations} iterations, {lower!r} <= g* <= {upper!r}"
    if not converged:
        message += f"; stopped at max_iter={max_iter} before the span fell below tol"
        warnings.warn(message, QGreedyUCBWarning, stacklevel=2)
    sol = evaluate(
        mdp,
        policy,
        reference=reference,
        method="rvi",
        converged=converged,
        iterations=iterations,
        message=message,
    )
    if not converged:
        return sol
    # checked as every answer: the exact gain in the bracket, no improving action
    reason = check_p2(mdp, sol, min(max(sol.gain, lower), upper))
    if reason:
        message += f"; the greedy policy fails the check: {reason}"
        warnings.warn(message, QGreedyUCBWarning, stacklevel=2)
        return replace(sol, converged=False, message=message)
    return sol


def _iterate(
    mdp: TabularMDP, reward: np.ndarray, reference: int, tau: float, tol: float, max_iter: int
) -> tuple[np.ndarray, float, float, int, bool]:
    """The iteration itself: the relative values, the bracket on g*, the iterations, and
    whether the span fell below ``tol``."""
    h = np.zeros(mdp.n_states)
    lower, upper = -np.inf, np.inf
    iterations = 0
    for iterations in range(1, max_iter + 1):
        w = (reward + tau * mdp.expected(h)).max(axis=1) + (1.0 - tau) * h
        diff = w - h
        lower, upper = float(diff.min()), float(diff.max())
        h = w - w[reference]
        if upper - lower <= tol * (1.0 + abs(upper)):
            return h, lower, upper, iterations, True
    return h, lower, upper, iterations, False
