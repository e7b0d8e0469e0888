"""One entry point over the exact solvers, and the linear program checked before it answers.

The occupation LP (:mod:`.lp`) is exact in its objective, but the policy read off its
frequencies is only as good as the frequencies: states whose long-run frequency is below the
solver's tolerance get no action from it. :func:`linear_program` therefore completes and
checks every LP answer (:mod:`.check`) and, where the check fails or HiGHS fails, answers by
a method that is exact by construction, says which in ``Solution.method`` and warns that the
LP was set aside:

- P2: policy iteration from the LP's policy (it also settles the states the LP leaves open);
- P1: the trade-off curve's two corners around the budget, mixed in one state
  (:func:`.tradeoff.constrained_optimum`).
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from ..errors import QGreedyUCBError, QGreedyUCBWarning
from ..mdp import TabularMDP, checked_mdp
from .check import RELATIVE, check_p1, check_p2
from .evaluate import evaluate
from .lp import LinearProgramFailed, OccupationAnswer, meet_budget, occupation_program
from .pi import policy_iteration
from .result import Solution
from .rvi import relative_value_iteration
from .tradeoff import constrained_optimum

METHODS: tuple[str, ...] = ("pi", "rvi", "lp")
# The P1 check's tolerance when the mixing probability is left as HiGHS gives it
# (exact_budget=False, for learners that re-plan often): HiGHS meets the budget to about 1e-9.
LOOSE = 1e-6


def solve(mdp: TabularMDP, *, method: str = "pi", power_budget: float | None = None) -> Solution:
    """Solve P2 with ``method`` or, given ``power_budget``, P1 (by the LP, checked).

    Raises:
        QGreedyUCBError: an unknown method, or a bad or infeasible power budget.
    """
    mdp = checked_mdp(mdp)
    if method not in METHODS:
        raise QGreedyUCBError(f"method={method!r}: unknown; allowed: {', '.join(METHODS)}")
    if power_budget is not None:
        return linear_program(mdp, power_budget=power_budget)
    if method == "pi":
        return policy_iteration(mdp)
    if method == "rvi":
        return relative_value_iteration(mdp)
    return linear_program(mdp)


def linear_program(
    mdp: TabularMDP,
    *,
    power_budget: float | None = None,
    reference: int = 0,
    exact_budget: bool = True,
) -> Solution:
    """Solve P2 (``power_budget=None``) or P1 (least delay with power <= budget) by the
    occupation LP (HiGHS), checked before it is returned.

    Args:
        mdp: the system (its ``lam`` is used by P2 only).
        power_budget: E_th of problem P1; None solves P2.
        reference: state whose bias is 0.
        exact_budget: set the P1 policy's mixing probability by root finding on the exact
            evaluation, so that it meets the budget to machine precision (False: as the LP
            gives it, to HiGHS's tolerance, about 1e-9, and checked to :data:`LOOSE`
            instead of 1e-9; four times faster, for learners that re-plan often).

    Returns:
        A :class:`Solution`. ``method`` is ``"lp"`` when the LP's answer passed the check
        (:mod:`.check`), else the method that answered (``"pi"`` for P2, ``"tradeoff"`` for
        P1), with a :class:`QGreedyUCBWarning`. For P1 the policy randomises in at most one
        state and ``multiplier`` is lambda*.

    Raises:
        QGreedyUCBError: a negative budget, or one below the least achievable power (the
            message gives that least power).
    """
    mdp = checked_mdp(mdp)
    reference = mdp.check_state("reference", reference)
    try:
        answer = occupation_program(mdp, power_budget=power_budget)
    except LinearProgramFailed as failed:
        answer, reason = None, str(failed)
    if power_budget is None:
        return _p2(mdp, answer, reason if answer is None else "", reference)
    return _p1(
        mdp, answer, reason if answer is None else "", float(power_budget), reference, exact_budget
    )


def _set_aside(reason: str, instead: str) -> None:
    warnings.warn(
        f"linear program set aside ({reason}); answered by {instead}",
        QGreedyUCBWarning,
        stacklevel=4,
    )


def _p2(mdp: TabularMDP, answer: OccupationAnswer | None, failed: str, reference: int) -> Solution:
    """The LP's P2 answer completed by policy iteration from its policy (the states it leaves
    open get their optimal actions; a right answer takes one or two improvement steps), and
    checked: the completed policy's gain must be the LP's objective."""
    start = None if answer is None else answer.policy.argmax(axis=1)
    sol = policy_iteration(mdp, initial=start, reference=reference)
    if answer is None:
        _set_aside(failed, "policy iteration")
        return sol
    reason = check_p2(mdp, sol, answer.objective)
    if reason:
        _set_aside(reason, "policy iteration")
        return sol
    return replace(
        sol, method="lp", message=f"{answer.message}; completed and checked by {sol.message}"
    )


def _p1(
    mdp: TabularMDP,
    answer: OccupationAnswer | None,
    failed: str,
    budget: float,
    reference: int,
    exact_budget: bool,
) -> Solution:
    """The LP's P1 answer with its unresolved states completed, checked; else the curve's."""
    reason = failed
    if answer is not None:
        policy = _complete(mdp, answer)
        assert answer.budget is not None
        if exact_budget and answer.multiplier:
            policy = meet_budget(mdp, policy, answer.budget)
        sol = evaluate(
            mdp,
            policy,
            reference=reference,
            method="lp",
            multiplier=answer.multiplier,
            iterations=answer.iterations,
            message=answer.message,
        )
        reason = check_p1(
            sol,
            answer.budget,
            answer.objective,
            RELATIVE if exact_budget else LOOSE,
            slope=answer.multiplier or 0.0,
        )
        if not reason:
            return sol
        budget = answer.budget
    _set_aside(reason, "the trade-off curve's corners around the budget")
    return constrained_optimum(mdp, budget)


def _complete(mdp: TabularMDP, answer: OccupationAnswer) -> np.ndarray:
    """The LP's P1 policy with its unresolved states' actions made optimal for P2 at lambda*
    given the resolved states' (policy iteration over the unresolved states alone; a state
    that mixes keeps its lower action there). Their frequency is below the solver's
    tolerance, so this moves the point by that much at most, but a routed action can cost
    more than that (the budget and the objective are checked to 1e-9)."""
    policy = answer.policy
    open_ = ~answer.resolved
    if not open_.any() or answer.multiplier is None:
        return policy
    rows = np.arange(mdp.n_states)
    lowest = (policy > 0).argmax(axis=1)
    keep = np.where(open_[:, None], mdp.valid, False)
    keep[rows[~open_], lowest[~open_]] = True
    fixed = TabularMDP(
        valid=keep,
        next_state=mdp.next_state,
        next_prob=mdp.next_prob,
        delay=mdp.delay,
        power=mdp.power,
        drops=mdp.drops,
        lam=answer.multiplier,
        drop_penalty=mdp.drop_penalty,
        start_state=mdp.start_state,
        name=mdp.name,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QGreedyUCBWarning)  # the check below judges it
        done = policy_iteration(fixed, initial=lowest)
    out = policy.copy()
    out[open_] = 0.0
    out[rows[open_], done.greedy[open_]] = 1.0
    return out
