"""The checks an exact answer passes before it is returned.

Every solver evaluates the policy it returns exactly (:func:`.evaluate.evaluate`); these
functions compare that evaluation with what the solver claims. A solver's ``converged=True``
means its check passed:

- P2 (maximise the average reward at ``lam``): the policy's exact gain equals the solver's
  objective within :data:`RELATIVE` and policy iteration's improvement step, on the policy's
  own bias, finds no action better by more than its tolerance in any state;
- P1 (least delay with power <= E): the policy's exact power is at most ``E (1 + RELATIVE)``
  and its exact cost (delay plus drop cost) equals the solver's objective within
  :data:`RELATIVE`.
"""

from __future__ import annotations

import numpy as np

from ..mdp import TabularMDP
from .result import Solution

RELATIVE = 1e-9  # the checks' relative tolerance
IMPROVEMENT = 1e-10  # policy iteration's improvement tolerance (relative), the same test
POWER_ROUNDING = 1e-14  # the exact evaluation's rounding of a power (relative)


def close(value: float, target: float, rel: float = RELATIVE) -> bool:
    """Whether ``value`` equals ``target`` within ``rel``, relative to ``|target|`` (or to 1
    below 1, so that a target of 0 is not a relative comparison with nothing)."""
    return bool(abs(value - target) <= rel * max(1.0, abs(target)))


def improvable(
    mdp: TabularMDP, policy: np.ndarray, bias: np.ndarray, tol: float = IMPROVEMENT
) -> np.ndarray:
    """States where policy iteration's improvement step, on ``bias``, finds an action better
    than ``policy`` ((S, A) probabilities) by more than ``tol`` (relative): (n,) int."""
    q = np.where(mdp.valid, mdp.reward + mdp.expected(bias), -np.inf)
    best = q.max(axis=1)
    current = (np.asarray(policy) * np.where(mdp.valid, q, 0.0)).sum(axis=1)
    return np.flatnonzero(current < best - tol * (1.0 + np.abs(best)))


def check_p2(mdp: TabularMDP, sol: Solution, objective: float, rel: float = RELATIVE) -> str:
    """Why ``sol`` is not P2's answer with optimal gain ``objective``, or "" when it is."""
    if not close(sol.gain, objective, rel):
        return f"the policy's exact gain {sol.gain!r} is not the solver's objective {objective!r}"
    if sol.bias is not None:
        better = improvable(mdp, sol.policy, sol.bias)
        if better.size:
            return (
                f"policy iteration's improvement step finds a better action in "
                f"{better.size} states (first: {int(better[0])})"
            )
    return ""


def check_p1(
    sol: Solution, power_budget: float, objective: float, rel: float = RELATIVE, slope: float = 0.0
) -> str:
    """Why ``sol`` is not P1's answer at ``power_budget`` with least cost ``objective``, or
    "" when it is.

    ``slope`` is lambda*, the curve's slope at the budget: the cost is compared within
    ``rel`` plus what the rounding of the exact power (:data:`POWER_ROUNDING`, relative) is
    worth along the curve. Near the least power of a slowly draining queue the slope can be
    4e7, and 2e-15 of power is then 1e-7 of delay."""
    if sol.power > power_budget * (1.0 + rel) + 1e-300:
        return f"the policy's exact power {sol.power!r} is over the budget {power_budget!r}"
    allowed = rel * max(1.0, abs(objective)) + abs(slope) * POWER_ROUNDING * abs(sol.power)
    if abs(sol.cost - objective) > allowed:
        return (
            f"the policy's exact delay (with the drop cost) {sol.cost!r} is not the "
            f"solver's objective {objective!r}"
        )
    return ""
