"""Occupation-measure linear programs (Puterman 1994, Sec. 8.8; Altman 1999) solved by HiGHS.

Variables ``x(s, a) >= 0`` over the valid pairs are long-run state-action frequencies:
``sum_a x(j, a) = sum_{s,a} x(s, a) P(j | s, a)`` for every ``j`` and ``sum x = 1``.
P2 maximises ``sum x R``; P1 minimises the delay ``sum x d`` subject to the power
``sum x e <= power_budget``, whose dual value is the Lagrange multiplier lambda*.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from ..mdp import TabularMDP
from .evaluate import evaluate
from .graph import reachable_states, route_to
from .result import Solution

if TYPE_CHECKING:
    from scipy.optimize import OptimizeResult


def linprog(*args: Any, **kwargs: Any) -> OptimizeResult:
    """:func:`scipy.optimize.linprog`, imported on first use: scipy.optimize is a fifth of the
    package's import time, and a process that only runs learners (a Ray worker) never needs
    it."""
    from scipy.optimize import linprog as highs

    return highs(*args, **kwargs)


_METHODS = ("highs", "highs-ipm", "highs-ds")
# A budget this close to the least power (relative) is taken as the least power: the printed
# floor (10 significant digits) is then always accepted.
BUDGET_TOLERANCE = 1e-9
# Rare states have occupation measures near HiGHS's default 1e-7 feasibility tolerance (for
# example alpha = 0.05), which is enough to land 1e-6 off the optimum; tighten it.
_TOLERANCES = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def _balance(mdp: TabularMDP) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray]:
    """Pairs (n, 2), equality matrix (S + 1, n) and right-hand side of the occupation LP.

    Only states reachable from the start take part, so the optimum is the best gain from the
    start state even when the MDP is not communicating.
    """
    S, _, K = mdp.next_state.shape
    pairs = np.argwhere(mdp.valid & reachable_states(mdp)[:, None])
    n = len(pairs)
    s, a = pairs[:, 0], pairs[:, 1]
    cols = np.arange(n)
    out_rows = mdp.next_state[s, a].ravel()
    out_vals = -mdp.next_prob[s, a].ravel()
    rows = np.concatenate([s, out_rows, np.full(n, S)])
    cols_all = np.concatenate([cols, np.repeat(cols, K), cols])
    vals = np.concatenate([np.ones(n), out_vals, np.ones(n)])
    A = sp.csr_matrix((vals, (rows, cols_all)), shape=(S + 1, n))
    b = np.zeros(S + 1)
    b[S] = 1.0
    return pairs, A, b


def _solve(c: np.ndarray, A_eq: sp.csr_matrix, b_eq: np.ndarray,
           A_ub: np.ndarray | None = None, b_ub: np.ndarray | None = None) -> OptimizeResult:
    """HiGHS, retrying other HiGHS methods on a solve error (seen near infeasibility); the
    last method's result when none succeeds."""
    for method in _METHODS:
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(0, None),
                      method=method, options=_TOLERANCES)
        if res.status in (0, 2):  # solved, or proven infeasible
            break
    return res


def _policy_from_occupation(mdp: TabularMDP, pairs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Policy (S, A) of an occupation measure; unvisited states are routed to the support."""
    S, A = mdp.valid.shape
    occ = np.zeros((S, A))
    x = np.where(x > 1e-10 * x.max(), x, 0.0)
    occ[pairs[:, 0], pairs[:, 1]] = x
    mass = occ.sum(axis=1)
    support = np.flatnonzero(mass > 0)
    det = route_to(mdp, np.where(mdp.valid, occ, -1.0).argmax(axis=1), support, strict=False)
    policy = np.zeros((S, A))
    policy[np.arange(S), det] = 1.0
    policy[support] = occ[support] / mass[support, None]
    return policy


def _meet_budget(mdp: TabularMDP, policy: np.ndarray, budget: float) -> np.ndarray:
    """Set the one mixing probability of a P1 policy so its exact power equals the budget.

    The LP gives the structure of the optimum (which state mixes which two actions) to the
    solver's tolerance; the probability itself is then found by root finding on the exact
    evaluation, so the returned policy meets the budget to machine precision.
    """
    mixed = np.flatnonzero((policy > 0).sum(axis=1) > 1)
    if len(mixed) != 1:
        return policy
    s = int(mixed[0])
    low, high = np.flatnonzero(policy[s] > 0)[[0, -1]]

    def mix(p: float) -> np.ndarray:
        out = policy.copy()
        out[s] = 0.0
        out[s, low], out[s, high] = 1.0 - p, p
        return out

    from scipy.optimize import brentq

    def excess(p: float) -> float:
        return evaluate(mdp, mix(p)).power - budget

    at_low, at_high = excess(0.0), excess(1.0)
    if at_low * at_high > 0:
        return policy
    if at_low == 0 or at_high == 0:
        return mix(0.0 if at_low == 0 else 1.0)
    return mix(brentq(excess, 0.0, 1.0, xtol=1e-15, rtol=4 * np.finfo(float).eps))


def _delay_cost(mdp: TabularMDP) -> np.ndarray:
    """Per-pair cost minimised by P1: delay plus the drop penalty, (S, A)."""
    return mdp.delay[:, None] + mdp.drop_penalty * mdp.expected_drops()


def least_power(mdp: TabularMDP) -> float:
    """The least achievable average power of any policy (an LP)."""
    pairs, A_eq, b_eq = _balance(mdp)
    res = _solve(mdp.power[pairs[:, 0], pairs[:, 1]], A_eq, b_eq)
    if res.status != 0:
        raise RuntimeError(f"least_power: HiGHS failed on every method: {res.message}")
    return float(res.fun)


def linear_program(
    mdp: TabularMDP, *, power_budget: float | None = None, reference: int = 0,
    exact_budget: bool = True,
) -> Solution:
    """Solve P2 (``power_budget=None``) or P1 (least delay with power <= budget) as an LP.

    Args:
        mdp: the system (its ``lam`` is used by P2 only).
        power_budget: E_th of problem P1; None solves P2.
        reference: state whose bias is 0.
        exact_budget: set the P1 policy's mixing probability by root finding on the exact
            evaluation, so that it meets the budget to machine precision (False: as the LP
            gives it, to HiGHS's tolerance, about 1e-9; four times faster, for learners that
            re-plan often).

    Returns:
        A :class:`Solution` (method ``"lp"``). For P1 the policy randomises in at most one
        state and ``multiplier`` is lambda*, read from the dual of the power constraint.

    Raises:
        ValueError: a negative budget, or one below the least achievable power (the message
            gives that least power).
    """
    reference = mdp.check_state("reference", reference)
    pairs, A_eq, b_eq = _balance(mdp)
    s, a = pairs[:, 0], pairs[:, 1]
    multiplier = None
    if power_budget is None:
        res = _solve(-mdp.reward[s, a], A_eq, b_eq)
    else:
        budget = float(power_budget)
        if not np.isfinite(budget) or budget < 0:
            raise QGreedyUCBError(f"power_budget={power_budget!r}: must be a finite number >= 0")
        floor = least_power(mdp)
        if budget < floor - BUDGET_TOLERANCE * max(1.0, floor):
            raise QGreedyUCBError(
                f"power_budget={power_budget!r}: infeasible; the least achievable average "
                f"power of this system is {floor:.10g}, allowed: power_budget >= "
                f"{floor:.10g} (budgets within {BUDGET_TOLERANCE:g} of it, relative, count "
                "as the least power)")
        budget = max(budget, floor)
        res = _solve(_delay_cost(mdp)[s, a], A_eq, b_eq,
                     A_ub=mdp.power[s, a][None, :], b_ub=np.array([budget]))
        if res.status == 0:
            multiplier = max(0.0, -float(res.ineqlin.marginals[0]))
    if res.status != 0:
        message = f"linear program failed: {res.message}"
        warnings.warn(message, QGreedyUCBWarning, stacklevel=2)
        return evaluate(mdp, np.argmax(mdp.valid, axis=1), method="lp", converged=False,
                        message=message)
    policy = _policy_from_occupation(mdp, pairs, np.asarray(res.x))
    if power_budget is not None and multiplier and exact_budget:
        policy = _meet_budget(mdp, policy, budget)
    message = f"HiGHS: {res.message}"
    return evaluate(mdp, policy, reference=reference, method="lp", multiplier=multiplier,
                    iterations=int(getattr(res, "nit", 0)), message=message)
