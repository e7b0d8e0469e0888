"""Occupation-measure linear programs (Puterman 1994, Sec. 8.8; Altman 1999) solved by HiGHS.

Variables ``x(s, a) >= 0`` over the valid pairs are long-run state-action frequencies:
``sum_a x(j, a) = sum_{s,a} x(s, a) P(j | s, a)`` for every ``j`` and ``sum x = 1``.
P2 maximises ``sum x R``; P1 minimises the delay ``sum x d`` subject to the power
``sum x e <= power_budget``, whose dual value is the Lagrange multiplier lambda*.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from ..caches import Latest
from ..errors import QGreedyUCBError
from ..mdp import TabularMDP, checked_mdp, mdp_key
from .evaluate import evaluate
from .graph import reachable_states, route_to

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


def _solve(
    c: np.ndarray,
    A_eq: sp.csr_matrix,
    b_eq: np.ndarray,
    A_ub: np.ndarray | None = None,
    b_ub: np.ndarray | None = None,
) -> OptimizeResult:
    """HiGHS, retrying other HiGHS methods on a solve error (seen near infeasibility); the
    last method's result when none succeeds."""
    for method in _METHODS:
        res = linprog(
            c,
            A_ub=A_ub,
            b_ub=b_ub,
            A_eq=A_eq,
            b_eq=b_eq,
            bounds=(0, None),
            method=method,
            options=_TOLERANCES,
        )
        if res.status in (0, 2):  # solved, or proven infeasible
            break
    return res


# Occupation frequencies at or below this are not resolved by the solve: HiGHS meets the
# balance equations to its feasibility tolerance (1e-10, below), and entries of that size are
# noise, with any sign and on any action. Such a state's action is not the LP's; read as one,
# it can make the LP's own chain transient (B = 200, C = 50, E = 4.1: noise entries serving 1
# packet a slot above q = 150 drove the queue up into a new recurrent class, power 6.75 for a
# budget of 4.1).
RESOLVED = 1e-9


def _policy_from_occupation(
    mdp: TabularMDP, pairs: np.ndarray, x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Policy (S, A) of an occupation measure, and the (S,) mask of its resolved states.

    Pairs of frequency above :data:`RESOLVED` give the policy of their states. Every other
    state is routed to those states (:func:`.graph.route_to`): each gets an action with a
    successor nearer to them, so no new recurrent class can form among the routed states and
    the chain keeps the LP's support.
    """
    S, A = mdp.valid.shape
    occ = np.zeros((S, A))
    x = np.where(x > RESOLVED, x, 0.0)
    occ[pairs[:, 0], pairs[:, 1]] = x
    mass = occ.sum(axis=1)
    support = np.flatnonzero(mass > 0)
    det = route_to(mdp, np.where(mdp.valid, occ, -1.0).argmax(axis=1), support, strict=False)
    policy = np.zeros((S, A))
    policy[np.arange(S), det] = 1.0
    policy[support] = occ[support] / mass[support, None]
    return policy, mass > 0


def meet_budget(mdp: TabularMDP, policy: np.ndarray, budget: float) -> np.ndarray:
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

    def excess(p: float) -> float:
        return evaluate(mdp, mix(p)).power - budget

    root = mixing_root(excess)
    return policy if root is None else mix(root)


def mixing_root(excess: Callable[[float], float]) -> float | None:
    """The mixing probability p in [0, 1] at which ``excess(p)`` (a policy's exact power
    minus the budget, as one state's mix moves from its first action to its second) is 0:
    an end where it is 0 there, else by root finding to machine precision; None when both
    ends are on the same side of the budget."""
    from scipy.optimize import brentq

    at_low, at_high = excess(0.0), excess(1.0)
    if at_low * at_high > 0:
        return None
    if at_low == 0 or at_high == 0:
        return 0.0 if at_low == 0 else 1.0
    return float(brentq(excess, 0.0, 1.0, xtol=1e-15, rtol=4 * np.finfo(float).eps))


def _delay_cost(mdp: TabularMDP) -> np.ndarray:
    """Per-pair cost minimised by P1: delay plus the drop penalty, (S, A)."""
    return mdp.delay[:, None] + mdp.drop_penalty * mdp.expected_drops()


def least_power(mdp: TabularMDP) -> float:
    """The least achievable average power of any policy (an LP), solved once a process for
    an MDP (the latest :data:`FLOORS_KEPT`: a learner that plans checks its budget against
    it, then solves P1, which checks it again)."""
    mdp = checked_mdp(mdp)
    key = mdp_key(mdp)
    found = _FLOORS.get(key)
    if found is not None:
        return float(found)
    pairs, A_eq, b_eq = _balance(mdp)
    res = _solve(mdp.power[pairs[:, 0], pairs[:, 1]], A_eq, b_eq)
    if res.status != 0:
        raise RuntimeError(f"least_power: HiGHS failed on every method: {res.message}")
    return float(_FLOORS.keep(key, float(res.fun)))


FLOORS_KEPT = 64
_FLOORS = Latest("solve.lp._FLOORS", FLOORS_KEPT)


class LinearProgramFailed(Exception):
    """HiGHS failed on every method (the message says how)."""


@dataclass(frozen=True, eq=False)
class OccupationAnswer:
    """What the occupation LP says, before any check.

    Attributes:
        policy: (S, A) the policy read off the frequencies (:func:`_policy_from_occupation`).
        objective: P2: the optimal gain (average reward); P1: the least cost D*(E).
        resolved: (S,) bool, the states whose action the frequencies give (the others are
            routed to them).
        multiplier: P1: lambda*, the dual value of the power constraint; P2: None.
        budget: P1: the budget solved for (a budget within :data:`BUDGET_TOLERANCE` of the
            least power is the least power); P2: None.
        iterations: HiGHS's iterations.
        message: HiGHS's message.
    """

    policy: np.ndarray
    objective: float
    resolved: np.ndarray
    multiplier: float | None
    budget: float | None
    iterations: int
    message: str


def occupation_program(mdp: TabularMDP, *, power_budget: float | None = None) -> OccupationAnswer:
    """Solve P2 (``power_budget=None``) or P1 (least delay with power <= budget) as an LP.

    The answer is not checked: :func:`qgreedyucb.solve.linear_program` checks it and sets it
    aside where it fails.

    Raises:
        QGreedyUCBError: a bad budget, or one below the least achievable power (the message
            gives that least power).
        LinearProgramFailed: HiGHS failed on every method.
    """
    mdp = checked_mdp(mdp)
    pairs, A_eq, b_eq = _balance(mdp)
    s, a = pairs[:, 0], pairs[:, 1]
    multiplier = budget = None
    if power_budget is None:
        res = _solve(-mdp.reward[s, a], A_eq, b_eq)
    else:
        if isinstance(power_budget, bool) or not isinstance(power_budget, int | float | np.number):
            raise QGreedyUCBError(
                f"power_budget={power_budget!r}: must be a number (the average power budget "
                f"E), got a {type(power_budget).__name__}"
            )
        budget = float(power_budget)
        if not np.isfinite(budget) or budget < 0:
            raise QGreedyUCBError(f"power_budget={power_budget!r}: must be a finite number >= 0")
        floor = least_power(mdp)
        if budget < floor - BUDGET_TOLERANCE * max(1.0, floor):
            raise QGreedyUCBError(
                f"power_budget={power_budget!r}: infeasible; the least achievable average "
                f"power of this system is {floor:.10g}, allowed: power_budget >= "
                f"{floor:.10g} (budgets within {BUDGET_TOLERANCE:g} of it, relative, count "
                "as the least power)"
            )
        budget = max(budget, floor)
        res = _solve(
            _delay_cost(mdp)[s, a],
            A_eq,
            b_eq,
            A_ub=mdp.power[s, a][None, :],
            b_ub=np.array([budget]),
        )
        if res.status == 0:
            multiplier = max(0.0, -float(res.ineqlin.marginals[0]))
    if res.status != 0:
        raise LinearProgramFailed(f"linear program failed: {res.message}")
    policy, resolved = _policy_from_occupation(mdp, pairs, np.asarray(res.x))
    objective = float(res.fun)
    return OccupationAnswer(
        policy=policy,
        objective=-objective if budget is None else objective,
        resolved=resolved,
        multiplier=multiplier,
        budget=budget,
        iterations=int(getattr(res, "nit", 0)),
        message=f"HiGHS: {res.message}",
    )
