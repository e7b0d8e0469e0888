"""One entry point over the exact solvers."""

from __future__ import annotations

from ..errors import QGreedyUCBError
from ..mdp import TabularMDP
from .lp import linear_program
from .pi import policy_iteration
from .result import Solution
from .rvi import relative_value_iteration

METHODS: tuple[str, ...] = ("pi", "rvi", "lp")


def solve(mdp: TabularMDP, *, method: str = "pi", power_budget: float | None = None
          ) -> Solution:
    """Solve P2 with ``method`` or, given ``power_budget``, P1 (always by the LP).

    Raises:
        ValueError: an unknown method, or a bad or infeasible power budget.
    """
    if method not in METHODS:
        raise QGreedyUCBError(f"method={method!r}: unknown; allowed: {', '.join(METHODS)}")
    if power_budget is not None:
        return linear_program(mdp, power_budget=power_budget)
    if method == "pi":
        return policy_iteration(mdp)
    if method == "rvi":
        return relative_value_iteration(mdp)
    return linear_program(mdp)
