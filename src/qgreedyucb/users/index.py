"""A capacity: the relaxation bound and the index policies' indices.

Relax ``sum_n c_n <= C_tot`` to hold on average, with a price ``nu`` per packet sent: each user
then solves its own problem, cost ``w (delay + kappa drops) + lam power + nu c``, with optimal
average cost ``g_n(nu)``. The dual function ``L(nu) = sum_n g_n(nu) - nu C_tot`` is concave
and piecewise linear, and its maximum over ``nu >= 0`` (found exactly, a step a piece:
:func:`_kink`) is a lower bound on the optimal cost of the coupled system (weak duality;
tight as N grows with C_tot / N fixed, by the law of large numbers). Under a power budget as
well, the bound is maximised over the price of power too (:func:`budget_bound`).

From the same per-user solutions come the indices: user n's k-th packet in state s is worth
``I_n(s, k) = Q_n(s, k - 1) - Q_n(s, k)``, the drop in its cost-to-go from sending it, with
``Q_n`` the user's action costs on its relaxed bias at the optimal price (the marginal,
Whittle-type index of Whittle 1988 and Nino-Mora's marginal productivity indices), and the
relaxed optimum as per-user tables (:func:`relaxed_split`). The policies that allocate each
slot's C_tot packets from them are :data:`INDEX_POLICIES`, built in :mod:`.rules`; the default
follows the relaxed optimum (it sacrifices a share of users in overload, as the relaxed
optimum does) and ``longest`` spreads service evenly (it can cost twice the bound there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..mdp import TabularMDP
from .system import MultiUserSystem

INDEX_POLICIES = ("relaxed", "marginal", "longest")
DEFAULT_INDEX = "relaxed"  # see the module text


def _priced(mdp: TabularMDP, weight: float, lam: float, nu: float) -> TabularMDP:
    """A user's system with every packet priced at ``nu``: cost ``w (delay + kappa drops) +
    lam power + nu c`` (as the MDP's delay, drops and power at weight 1)."""
    sent = np.where(mdp.valid, np.arange(mdp.n_actions)[None, :], 0)
    return TabularMDP(
        valid=mdp.valid,
        next_state=mdp.next_state,
        next_prob=mdp.next_prob,
        delay=weight * mdp.delay,
        power=lam * mdp.power + nu * sent,
        drops=mdp.drops,
        lam=1.0,
        drop_penalty=weight * mdp.drop_penalty,
        start_state=mdp.start_state,
        name=mdp.name,
    )


def _counting(mdp: TabularMDP) -> TabularMDP:
    """The same system whose "power" is the packets sent (to average them exactly)."""
    sent = np.where(mdp.valid, np.arange(mdp.n_actions)[None, :], 0).astype(float)
    return TabularMDP(
        valid=mdp.valid,
        next_state=mdp.next_state,
        next_prob=mdp.next_prob,
        delay=np.zeros(mdp.n_states),
        power=sent,
        drops=np.zeros_like(mdp.drops),
        lam=1.0,
        start_state=mdp.start_state,
        name=mdp.name,
    )


@dataclass(frozen=True)
class Relaxed:
    """The relaxed problem at one packet price: the total optimal cost (price included),
    the packets sent a slot in all, and per distinct user system its solution."""

    nu: float
    cost: float
    sent: float
    solutions: dict[tuple[Any, float], Any]


def relaxed(
    system: MultiUserSystem, nu: float, lam: float | None = None, start: Relaxed | None = None
) -> Relaxed:
    """Every user's own optimum at packet price ``nu`` and power price ``lam`` (default the
    system's), one solve per distinct system (each started from its policy in ``start``, a
    relaxed problem at a nearby price, when given)."""
    from ..solve import policy_iteration

    cost, sent, solutions = 0.0, 0.0, {}
    for key, count, mdp in _groups(system):
        initial = None if start is None else _deterministic(start.solutions[key].policy)
        priced = _priced(mdp, key[1], system.lam if lam is None else lam, nu)
        sol = policy_iteration(priced, initial=initial)
        solutions[key] = sol
        cost += count * -sol.gain
        sent += count * _average(sol, np.arange(mdp.n_actions, dtype=float)[None, :])
    return Relaxed(nu, cost, sent, solutions)


def _average(sol: Any, table: np.ndarray) -> float:
    """The long-run average of a per-(state, action) quantity under a solution's policy, from
    its start state (its distribution)."""
    pi = np.asarray(sol.policy, dtype=float)
    return float(np.asarray(sol.distribution) @ (pi * table).sum(axis=1))


def _kink(
    f: Any, lo: float, at_lo: tuple[float, float, Any], hi: float, at_hi: tuple[float, float, Any]
) -> tuple[float, tuple[float, float, Any], tuple[Any, Any]]:
    """The maximum of a concave piecewise-linear function on [lo, hi], its slope positive at
    lo and not positive at hi; ``f(x)`` returns (value, slope, what else). The lines at the
    two ends meet at x; where f reaches the lines there x is the kink, else x replaces the end
    on its side (a step a piece: exact in as many evaluations as there are pieces between).
    Returns x, f(x) and what the two pieces' ends returned (the two sides of the kink)."""
    best = max((lo, at_lo), (hi, at_hi), key=lambda t: t[1][0])
    for _ in range(200):
        (v_lo, s_lo, _), (v_hi, s_hi, _) = at_lo, at_hi
        if s_hi >= 0 or s_lo - s_hi <= 0:
            break
        x = (v_hi - v_lo + s_lo * lo - s_hi * hi) / (s_lo - s_hi)
        if not lo < x < hi:
            break
        here = f(x)
        line = v_lo + s_lo * (x - lo)
        if here[0] >= best[1][0]:
            best = (x, here)
        if here[0] >= line - 1e-12 * max(1.0, abs(line)) or here[1] == 0:
            break
        if here[1] > 0:
            lo, at_lo = x, here
        else:
            hi, at_hi = x, here
    return best[0], best[1], (at_lo[2], at_hi[2])


def relaxation_bound(system: MultiUserSystem) -> tuple[float, Relaxed]:
    """``max_nu L(nu)``, a lower bound on the optimal cost under the capacity, and the
    relaxed problem at the maximising price (P2: the system's ``lam``)."""
    bound, best, _ = _bound_and_sides(system)
    return bound, best


def _bound_and_sides(
    system: MultiUserSystem, lam: float | None = None
) -> tuple[float, Relaxed, tuple[Relaxed, Relaxed]]:
    """The bound, the relaxed problem at the maximising price, and the relaxed problems just
    below and just above the optimal price (sending more and less than the capacity), at the
    power price ``lam`` (default the system's)."""
    if system.capacity is None:
        raise QGreedyUCBError("capacity: the relaxation bound needs a capacity; give one")
    cap = system.capacity
    free = relaxed(system, 0.0, lam)
    if free.sent <= cap:  # the capacity does not bind on average
        return free.cost, free, (free, free)
    hi, last = 1.0, free
    while (last := relaxed(system, hi, lam, last)).sent > cap:
        hi *= 2.0
        if hi > 1e15:
            raise QGreedyUCBError(f"capacity={cap}: no packet price meets it")

    def dual(nu: float) -> tuple[float, float, Relaxed]:
        r = relaxed(system, nu, lam, last)
        return r.cost - nu * cap, r.sent - cap, r

    at_lo = (free.cost, free.sent - cap, free)
    at_hi = (last.cost - hi * cap, last.sent - cap, last)
    _, (bound, _, best), sides = _kink(dual, 0.0, at_lo, hi, at_hi)
    return bound, best, sides


def index_tables(
    system: MultiUserSystem, at: Relaxed, firsts: list[int] | None = None
) -> list[np.ndarray]:
    """The marginal indices ``I(s, k)``, k = 1..C, of each distinct user system (the users
    ``firsts``; default every user), (S, C) arrays, from its relaxed bias at the price
    ``at.nu`` (the price itself left out: an index is what the packet is worth to its
    user); ``-inf`` where the k-th packet is not allowed."""
    out = []
    for n in range(system.n_users) if firsts is None else firsts:
        user, w, mdp = system.users[n], system.weights[n], system.mdps[n]
        h = np.asarray(at.solutions[(user, w)].bias)  # relative values of the reward
        unpriced = _priced(mdp, w, system.lam, 0.0)
        value = np.where(mdp.valid, unpriced.reward + unpriced.expected(h), 0.0)
        gain = value[:, 1:] - value[:, :-1]  # sending k rather than k - 1 packets
        out.append(np.where(mdp.valid[:, 1:], gain, -np.inf))  # -inf: not allowed
    return out


def relaxed_split(
    system: MultiUserSystem, firsts: list[int], user_type: np.ndarray, S: int
) -> tuple[np.ndarray, np.ndarray]:
    """The relaxed optimum as per-user tables: at the optimal price every distinct system
    has a policy just below it (sending more) and just above (sending less); of each
    system whose two differ, the first users in the share that meets the capacity on
    average take the first, the rest the second. Returns (tables (P, S), table of each user)."""
    from ..solve import evaluate

    _, _, (below, above) = _bound_and_sides(system)
    share = _share(system, (below, above))
    tables: list[np.ndarray] = []
    policy_of = np.empty(system.n_users, dtype=np.int32)
    for t, first in enumerate(firsts):
        key = (system.users[first], system.weights[first])
        more = _deterministic(below.solutions[key].policy)
        less = _deterministic(above.solutions[key].policy)
        members = np.flatnonzero(user_type == t)
        tables.append(more)
        policy_of[members] = len(tables) - 1
        if not np.array_equal(more, less):
            mdp = system.mdps[first]
            if (
                evaluate(_counting(mdp), less, bias=False).power
                < evaluate(_counting(mdp), more, bias=False).power
            ):
                tables.append(less)
                policy_of[members[round(share * len(members)) :]] = len(tables) - 1
    requests = np.zeros((len(tables), S), dtype=np.int32)
    for p, table in enumerate(tables):
        requests[p, : len(table)] = table
    return requests, policy_of


def _deterministic(policy: Any) -> np.ndarray:
    """A policy as one action a state ((S, A) probabilities of one action each, or (S,))."""
    policy = np.asarray(policy)
    return policy.argmax(axis=1) if policy.ndim == 2 else policy.astype(np.int64)


def _groups(system: MultiUserSystem) -> list[tuple[tuple[Any, float], int, Any]]:
    """Each distinct (system, weight): its key, its number of copies, its MDP."""
    firsts, user_type = system.distinct()
    counts = np.bincount(user_type, minlength=len(firsts))
    return [
        ((system.users[i], system.weights[i]), int(n), system.mdps[i])
        for i, n in zip(firsts, counts, strict=True)
    ]


def _share(system: MultiUserSystem, sides: tuple[Relaxed, Relaxed]) -> float:
    """The share of the side below the price that meets the capacity on average."""
    below, above = sides
    cap = float(system.capacity or 0)
    if below.sent > cap and below.sent > above.sent:
        return (cap - above.sent) / (below.sent - above.sent)
    return 1.0


def relaxed_parts(system: MultiUserSystem, sides: tuple[Relaxed, Relaxed]) -> dict[str, float]:
    """The relaxed optimum's averages (its two sides in the share that meets the capacity on
    average): weighted delay, weighted drop cost, packets lost, power, all users."""
    from ..solve import evaluate

    share = _share(system, sides)
    parts = {"delay": 0.0, "drop_cost": 0.0, "drops": 0.0, "power": 0.0}
    for side, weight in ((sides[0], share), (sides[1], 1.0 - share)):
        if weight == 0.0:
            continue
        for (user, w), n, mdp in _groups(system):
            point = evaluate(mdp, side.solutions[(user, w)].policy, bias=False)
            k = weight * n
            parts["delay"] += k * w * point.delay
            parts["drop_cost"] += k * w * mdp.drop_penalty * point.drops
            parts["drops"] += k * point.drops
            parts["power"] += k * point.power
    return parts


def budget_bound(
    system: MultiUserSystem, power_budget: float
) -> tuple[float, float, float, dict[str, float]]:
    """A lower bound on the least weighted delay and drop cost under the capacity and the
    power budget E: ``max over lam >= 0 of [B(lam) - lam E]``, B the relaxation bound at the
    power price lam (concave and piecewise linear in lam; its supergradient is the relaxed
    optimum's power minus E, so lambda* is found as nu* is, by :func:`_kink`). Returns the
    bound, lambda*, the packet price there, and the relaxed optimum's averages (the two
    sides of lambda* in the share that meets E)."""

    def at(lam: float) -> tuple[float, float, tuple[dict[str, float], float]]:
        bound, _, sides = _bound_and_sides(system, lam)
        parts = relaxed_parts(system, sides)
        nu = max(r.nu for r in sides)
        return bound - lam * power_budget, parts["power"] - power_budget, (parts, nu)

    at_lo = at(0.0)
    if at_lo[1] <= 0:  # the budget does not bind
        return at_lo[0], 0.0, at_lo[2][1], at_lo[2][0]
    hi = 1.0
    while (at_hi := at(hi))[1] > 0:
        hi *= 2.0
        if hi > 1e15:
            raise QGreedyUCBError(
                f"power_budget={power_budget!r}: no price of power meets it under this capacity"
            )
    lam, (value, _, (_, nu)), ((p_lo, _), (p_hi, _)) = _kink(at, 0.0, at_lo, hi, at_hi)
    gap = p_lo["power"] - p_hi["power"]
    share = 1.0 if gap <= 0 else min(1.0, max(0.0, (power_budget - p_hi["power"]) / gap))
    mixed = {k: share * p_lo[k] + (1.0 - share) * p_hi[k] for k in p_lo}
    return value, lam, nu, mixed


def solve_bound(system: MultiUserSystem, power_budget: float | None = None) -> Any:
    """The relaxation bound as an answer: ``cost`` is the bound, the parts are the relaxed
    optimum's averages (which meet the capacity on average only), ``price`` the packet's.
    Under a power budget (P1) the bound on the least delay and drop cost, with ``multiplier``
    lambda* (:func:`budget_bound`)."""
    from .exact import UsersAnswer, _budget, _check_lam

    lam: float | None = None
    if power_budget is None:
        bound, best, sides = _bound_and_sides(system)
        nu, parts = best.nu, relaxed_parts(system, sides)
    else:
        _check_lam(system)
        bound, lam, nu, parts = budget_bound(system, _budget(power_budget))
    return UsersAnswer(
        method="bound",
        cost=bound,
        delay=parts["delay"],
        drop_cost=parts["drop_cost"],
        drops=parts["drops"],
        power=parts["power"],
        power_budget=None if power_budget is None else float(power_budget),
        multiplier=lam,
        price=nu,
        bound=bound,
    )
