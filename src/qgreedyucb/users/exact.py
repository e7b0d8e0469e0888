"""Exact answers for the multi-user system.

* :func:`solve_joint`: the product MDP (every user's state; the joint actions valid under the
  capacity) through the single queue's solvers: problem P2 at the system's lam by policy
  iteration, problem P1 under a power budget by the linear program, with lambda*. Exact, and
  only for small N: the product grows as the product of the users' sizes (refused, before
  allocating, when it does not fit).
* :func:`solve_decomposed`: a power budget alone (no capacity) decomposes exactly at any N. The
  users then interact only through the average power, and the Lagrangian is exact: at a common
  lambda each user solves its own P2, each user's optimal (power, weighted cost) moves along
  its own convex trade-off curve, the total power is nonincreasing in lambda, and lambda* is
  where it crosses E. There every switching user's segment has slope lambda*, so which users
  switch does not change the cost; all but at most one switch whole, and that one randomises
  between its two corners.

Once every action is allowed, a user's trade-off curve may join two corners that live in
different regimes: sending nothing keeps a full buffer full, sending everything keeps a short
queue short. Between such corners no policy that mixes in one state walks the segment (any
positive chance of stopping ends, for good, in the full regime), and the segment's points are
reached by time-sharing the two corners' policies (long epochs of each, in the proportion
``randomised``): a policy that is not stationary, whose long-run averages are the segment's.
The decomposition's D*(E) is that optimum (the joint linear program's value, over every
policy). The joint solver returns a stationary policy and checks it; where it cannot reach
the segment it returns the corner of most power within the budget, exactly evaluated, with
``converged=False``, the optimum over every policy beside it, and the linear program's warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..caches import Latest
from ..errors import QGreedyUCBError
from ..mdp import TabularMDP, mdp_key
from .system import MultiUserSystem


@dataclass(frozen=True)
class UsersAnswer:
    """An exact answer for a multi-user system.

    Attributes:
        method: ``"joint"`` (the product MDP) or ``"decompose"`` (the budget decomposition).
        cost: the average cost per slot: the weighted delay and drop cost, plus lam times
            the power under P2 (a price), without it under P1 (a budget).
        delay: the weighted delay per slot, sum_n w_n q_n / mu_n on average.
        drop_cost: the weighted drop cost per slot, sum_n w_n kappa_n drops_n on average.
        drops: the packets lost per slot, all users together.
        power: the average power per slot, all users together.
        power_budget: E under P1, else None.
        multiplier: lambda* under P1 (0 when the budget does not bind), else None.
        users: per distinct user system (with the number of its copies): its delay, drops,
            power and the policy (or, for the one that randomises, its two corners and the
            weight of the second).
        policy: the joint policy, (S, A) probabilities, for ``"joint"``; else None.
        converged: whether the answer passed the solver's check (``"joint"``: the policy's
            exact point is the optimum's; see the module text for when a P1 optimum is not
            reached by a stationary policy); ``message`` says why not.
        optimum: where ``"joint"`` under a budget did not converge, the optimum over every
            policy (time-sharing two corners), which its feasible corner is above; else None.
        bound: for ``"bound"`` and the index policies, the relaxation bound under the
            capacity (:mod:`.index`); price: the packet price it is reached at.
    """

    method: str
    cost: float
    delay: float
    drop_cost: float
    drops: float
    power: float
    power_budget: float | None = None
    multiplier: float | None = None
    users: list[dict[str, Any]] = field(default_factory=list)
    policy: np.ndarray | None = field(default=None, repr=False)
    converged: bool = True
    message: str = ""
    optimum: float | None = None
    bound: float | None = None
    price: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The answer as ``users solve --json`` prints it (the joint policy left out)."""
        return {
            "method": self.method,
            "cost": self.cost,
            "delay": self.delay,
            "drop_cost": self.drop_cost,
            "drops": self.drops,
            "power": self.power,
            "power_budget": self.power_budget,
            "multiplier": self.multiplier,
            "users": self.users,
            "converged": self.converged,
            "message": self.message,
            "optimum": self.optimum,
            "bound": self.bound,
            "price": self.price,
        }


def solve_joint(system: MultiUserSystem, power_budget: float | None = None) -> UsersAnswer:
    """The joint optimum from the product MDP: P2 at ``system.lam`` by policy iteration, or
    P1 under ``power_budget`` by the linear program (lambda* its multiplier)."""
    from ..solve import evaluate, linear_program, policy_iteration

    product, lost = system.product_mdp()
    optimum = None
    if power_budget is None:
        sol = policy_iteration(product)
    else:
        _check_lam(system)
        sol = linear_program(product, power_budget=_budget(power_budget))
        if not sol.converged:
            sol, optimum = _feasible_corner(product, sol, float(power_budget))
    cost = -sol.gain if power_budget is None else sol.cost
    packets = evaluate(_with_drops(product, lost), sol.policy)
    return UsersAnswer(
        method="joint",
        cost=float(cost),
        delay=float(sol.delay),
        drop_cost=float(sol.drops),
        drops=float(packets.drops),
        power=float(sol.power),
        power_budget=None if power_budget is None else float(power_budget),
        multiplier=None if power_budget is None else float(sol.multiplier or 0.0),
        policy=np.asarray(sol.policy),
        converged=bool(sol.converged),
        message=sol.message,
        optimum=optimum,
    )


def _feasible_corner(mdp: TabularMDP, failed: Any, budget: float) -> tuple[Any, float]:
    """Where no stationary policy found reaches the optimum under a budget: the trade-off
    curve's corner of most power within the budget (exactly evaluated, feasible), and the
    optimum over every policy, the segment's point at the budget (time-sharing its corners)."""
    from dataclasses import replace as copy

    from ..solve import evaluate, tradeoff_curve

    curve = tradeoff_curve(mdp)
    right = next(v for v in curve if v.power <= budget * (1 + 1e-12))
    left = next(v for v in reversed(curve) if v.power >= right.power)
    higher = [v for v in curve if v.power > budget]
    if higher:
        left = higher[-1]
    share = (left.power - budget) / (left.power - right.power) if left is not right else 1.0
    optimum = left.cost + share * (right.cost - left.cost)
    sol = evaluate(mdp, np.asarray(right.policy), multiplier=failed.multiplier)
    message = (
        f"{failed.message}; no stationary policy found reaches the segment at E: returned "
        f"the corner of power {right.power:.10g} <= E (cost {right.cost:.10g}); time-sharing "
        f"it with the corner of power {left.power:.10g} reaches the optimum {optimum:.10g}"
    )
    return copy(sol, converged=False, message=message), optimum


def _with_drops(mdp: TabularMDP, drops: np.ndarray) -> TabularMDP:
    """The same system counting packets lost (unweighted, at no cost)."""
    return TabularMDP(
        valid=mdp.valid,
        next_state=mdp.next_state,
        next_prob=mdp.next_prob,
        delay=mdp.delay,
        power=mdp.power,
        drops=drops,
        lam=mdp.lam,
        drop_penalty=0.0,
        start_state=mdp.start_state,
        name=mdp.name,
    )


def _check_lam(system: MultiUserSystem) -> None:
    from ..learn.constrained import check_lam_unused

    check_lam_unused(system.lam)


def _budget(power_budget: Any) -> float:
    if isinstance(power_budget, bool) or not isinstance(power_budget, int | float | np.number):
        raise QGreedyUCBError(f"power_budget={power_budget!r}: must be a number >= 0")
    if not (math.isfinite(float(power_budget)) and power_budget >= 0):
        raise QGreedyUCBError(f"power_budget={power_budget!r}: must be a finite number >= 0")
    return float(power_budget)


# --- the budget decomposition ----------------------------------------------------------------


@dataclass(frozen=True)
class _Group:
    """The copies of one distinct user system: its MDP, weight, users and curve."""

    index: int  # the first user of the group
    mdp: TabularMDP
    weight: float
    count: int
    corners: list[dict[str, Any]]  # from least delay to least power, with their lam ranges


def _groups(system: MultiUserSystem) -> list[_Group]:
    """The distinct (system, weight) pairs, each with its trade-off corners (:func:`_group_of`)."""
    firsts, user_type = system.distinct()
    counts = np.bincount(user_type, minlength=len(firsts))
    return [
        _group_of(i, system.mdps[i], system.weights[i], int(n))
        for i, n in zip(firsts, counts, strict=True)
    ]


def _group_of(index: int, mdp: TabularMDP, w: float, count: int) -> _Group:
    """``count`` copies of one user system of weight ``w``, with its trade-off corners
    (:func:`_corners`)."""
    return _Group(index, mdp, w, count, _corners(mdp, w))


_CORNERS_KEPT = 256  # the user systems whose corners a process remembers (the latest)
_CORNERS = Latest("users.exact._CORNERS", _CORNERS_KEPT)


def _corners(mdp: TabularMDP, w: float) -> list[dict[str, Any]]:
    """A user system's trade-off corners, (power, delay, drops, cost, policy) exactly
    evaluated, and the lam interval on which each is optimal (times the weight: the user's
    own price of power is lam / w). Remembered by the MDP's digest: a run's setup, its
    reference and its scores ask for the same true systems' corners (the corners are read,
    never changed)."""
    key = (mdp_key(mdp), w)
    found = _CORNERS.get(key)
    return found if found is not None else _CORNERS.keep(key, _compute_corners(mdp, w))


def _compute_corners(mdp: TabularMDP, w: float) -> list[dict[str, Any]]:
    from ..solve import evaluate, tradeoff_curve

    corners = []
    for v in tradeoff_curve(mdp):
        point = evaluate(mdp, np.asarray(v.policy))
        corners.append(
            {
                "power": float(point.power),
                "delay": float(point.delay),
                "drops": float(point.drops),
                "cost": float(point.cost),
                "policy": list(v.policy),
                "lam_min": w * v.lam_min,
                "lam_max": math.inf if w == 0 else w * v.lam_max,
            }
        )
    if w == 0:  # no cost but power: the least-power corner at every lam
        corners = [{**corners[-1], "lam_min": 0.0, "lam_max": math.inf}]
    return corners


def _corner_at(group: _Group, lam: float, left: bool) -> int:
    """The corner optimal at ``lam`` (at a breakpoint: the one on its ``left``, of more
    power, or on its right)."""
    for i, c in enumerate(group.corners):
        if (c["lam_max"] > lam) or (left and c["lam_max"] >= lam):
            return i
    return len(group.corners) - 1


def _total(groups: list[_Group], pick: list[int], key: str) -> float:
    return math.fsum(g.count * g.corners[i][key] for g, i in zip(groups, pick, strict=True))


def _weighted(groups: list[_Group], pick: list[int], key: str) -> float:
    return math.fsum(
        g.weight * g.count * g.corners[i][key] for g, i in zip(groups, pick, strict=True)
    )


def solve_decomposed(system: MultiUserSystem, power_budget: float | None = None) -> UsersAnswer:
    """The exact optimum without a capacity, user by user: P2 at ``system.lam`` (each user
    its own P2), or P1 under ``power_budget`` by the decomposition of the module text."""
    if system.capacity is not None:
        raise QGreedyUCBError(
            f"capacity={system.capacity}: the decomposition is exact for a power budget "
            "alone; a capacity couples the users in every slot; allowed: method='joint' "
            "(small N), or no capacity"
        )
    groups = _groups(system)
    if power_budget is None:
        pick = [_corner_at(g, system.lam, left=True) for g in groups]
        return _answer(system, groups, pick, None, None, (None, 0.0))
    _check_lam(system)
    budget = _budget(power_budget)
    return _constrained(system, groups, budget)


def _constrained(system: MultiUserSystem, groups: list[_Group], budget: float) -> UsersAnswer:
    """P1 by the decomposition: lambda*, the corners on either side, the switching users."""
    least = [len(g.corners) - 1 for g in groups]
    floor = _total(groups, least, "power")
    if budget < floor * (1 - 1e-9):
        raise QGreedyUCBError(
            f"power_budget={budget!r}: infeasible; the least achievable average power of "
            f"these users is {floor:.10g}, allowed: power_budget >= {floor:.10g}"
        )
    fastest = [0 if g.weight > 0 else len(g.corners) - 1 for g in groups]
    if budget >= _total(groups, fastest, "power"):
        return _answer(system, groups, fastest, budget, 0.0, (None, 0.0))
    breaks = sorted({c["lam_max"] for g in groups for c in g.corners if c["lam_max"] < math.inf})
    lo, hi = 0, len(breaks) - 1  # the first breakpoint whose right side meets the budget
    while lo < hi:
        mid = (lo + hi) // 2
        right = [_corner_at(g, breaks[mid], left=False) for g in groups]
        lo, hi = (lo, mid) if _total(groups, right, "power") <= budget else (mid + 1, hi)
    lam = breaks[lo]
    left = [_corner_at(g, lam, left=True) for g in groups]
    right = [_corner_at(g, lam, left=False) for g in groups]
    excess = _total(groups, left, "power") - budget
    return _answer(system, groups, left, budget, lam, _switch(groups, left, right, excess))


def _switch(
    groups: list[_Group], left: list[int], right: list[int], excess: float
) -> tuple[dict[int, tuple[int, float]] | None, float]:
    """Which copies of each group move to the corner of less power at lambda*: per group,
    (copies moved whole, the fraction of one more), and the power they save in all."""
    moves: dict[int, tuple[int, float]] = {}
    left_over = excess
    for j, g in enumerate(groups):
        if left[j] == right[j] or left_over <= 0:
            continue
        step = g.corners[left[j]]["power"] - g.corners[right[j]]["power"]
        whole = min(g.count, int(left_over // step))
        part = 0.0 if whole == g.count else min(1.0, (left_over - whole * step) / step)
        moves[j] = (whole, part)
        left_over -= (whole + part) * step
    return moves, excess - max(left_over, 0.0)


def _answer(
    system: MultiUserSystem,
    groups: list[_Group],
    pick: list[int],
    budget: float | None,
    lam: float | None,
    switched: tuple[dict[int, tuple[int, float]] | None, float],
) -> UsersAnswer:
    """The totals and the per-group table of the corners picked, after the switches."""
    moves, saved = switched
    moves = moves or {}
    price = system.lam if budget is None else lam or 0.0
    delay, drop_cost = _weighted(groups, pick, "delay"), 0.0
    drops, power = _total(groups, pick, "drops"), _total(groups, pick, "power")
    rows, shift = [], {"delay": 0.0, "drop_cost": 0.0, "drops": 0.0}
    for j, (g, i) in enumerate(zip(groups, pick, strict=True)):
        here = g.corners[i]
        drop_cost += g.weight * g.count * (here["cost"] - here["delay"])
        row = {"first_user": g.index, "copies": g.count, "weight": g.weight, **_point(here)}
        if j in moves:
            whole, part = moves[j]
            there = g.corners[i + 1]
            n = whole + part
            shift["delay"] += g.weight * n * (there["delay"] - here["delay"])
            shift["drop_cost"] += (
                g.weight * n * ((there["cost"] - there["delay"]) - (here["cost"] - here["delay"]))
            )
            shift["drops"] += n * (there["drops"] - here["drops"])
            row.update(switched_whole=whole, randomised=part, other=_point(there))
        rows.append(row)
    delay, drop_cost = delay + shift["delay"], drop_cost + shift["drop_cost"]
    power -= saved
    cost = delay + drop_cost + (price * power if budget is None else 0.0)
    return UsersAnswer(
        method="decompose",
        cost=cost,
        delay=delay,
        drop_cost=drop_cost,
        drops=drops + shift["drops"],
        power=power,
        power_budget=budget,
        multiplier=lam,
        users=rows,
    )


def _point(corner: dict[str, Any]) -> dict[str, Any]:
    return {k: corner[k] for k in ("delay", "drops", "power", "policy")}
