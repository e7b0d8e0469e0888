"""The multi-user system's exact answers: the product MDP against an independent build, the
budget decomposition against the joint linear program, and the refusals."""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import replace

import numpy as np
import pytest

from qgreedyucb import QueueSystem, linear_program, policy_iteration
from qgreedyucb.errors import QGreedyUCBError
from qgreedyucb.mdp import TabularMDP
from qgreedyucb.users import (
    MultiUserSystem,
    parse_users,
    solve_decomposed,
    solve_joint,
    user_system,
)
from qgreedyucb.users.index import (
    DEFAULT_INDEX,
    INDEX_POLICIES,
    relaxation_bound,
    relaxed,
    solve_bound,
)
from qgreedyucb.users.rules import solve_index


def users_of(text: str, copies: int = 1) -> tuple[tuple[QueueSystem, ...], tuple[float, ...]]:
    pairs = [user_system(i, u) for i, u in enumerate(parse_users(text, copies))]
    return tuple(u for u, _ in pairs), tuple(w for _, w in pairs)


TWO = "B=4,M=2,alpha=0.3,C=2,drop_penalty=5; B=3,M=1,alpha=0.5,C=2,drop_penalty=2,weight=2"
THREE = (
    "B=3,M=1,alpha=0.4,C=1,drop_penalty=3; B=4,M=2,alpha=0.25,C=2,weight=0.5;"
    " B=3,arrivals=0:0.5,1:0.3,2:0.2,C=2,drop_penalty=1"
)
GENERAL = (
    "B=3,M=1,alpha=0.5,C=2,channel_gains=1,0.5,channel_matrix=0.9,0.1;0.3,0.7;"
    " B=4,M=2,alpha=0.3,C=2,overflow=reject"
)


def curve_value(mdp: TabularMDP, budget: float) -> float:
    """D*(E) read off the trade-off curve: the segment's point at the budget (the optimum
    over every policy, time-sharing included)."""
    from qgreedyucb import tradeoff_curve

    curve = tradeoff_curve(mdp)
    if budget >= curve[0].power:
        return curve[0].cost
    a = next(v for v in reversed(curve) if v.power >= budget)
    b = next(v for v in curve if v.power < budget)
    return a.cost + (a.power - budget) / (a.power - b.power) * (b.cost - a.cost)


def independent_product(system: MultiUserSystem) -> TabularMDP:
    """The product MDP built state by state, action by action, outcome by outcome."""
    mdps = system.mdps
    states = list(itertools.product(*(range(m.n_states) for m in mdps)))
    actions = list(itertools.product(*(range(m.n_actions) for m in mdps)))
    outcomes = list(itertools.product(*(range(m.next_state.shape[2]) for m in mdps)))
    index = {s: i for i, s in enumerate(states)}
    S, A, K = len(states), len(actions), len(outcomes)
    valid = np.zeros((S, A), dtype=bool)
    next_state = np.repeat(np.arange(S)[:, None, None], A, axis=1).repeat(K, axis=2)
    next_prob = np.zeros((S, A, K))
    next_prob[:, :, 0] = 1.0
    drops, power, delay = np.zeros((S, A, K)), np.zeros((S, A)), np.zeros(S)
    for i, s in enumerate(states):
        delay[i] = sum(w * m.delay[x] for m, w, x in zip(mdps, system.weights, s, strict=True))
        for j, a in enumerate(actions):
            ok = all(m.valid[x, c] for m, x, c in zip(mdps, s, a, strict=True))
            if not ok or (system.capacity is not None and sum(a) > system.capacity):
                continue
            valid[i, j] = True
            power[i, j] = sum(m.power[x, c] for m, x, c in zip(mdps, s, a, strict=True))
            for k, o in enumerate(outcomes):
                parts = list(zip(mdps, system.weights, s, a, o, strict=True))
                nxt = tuple(int(m.next_state[x, c, y]) for m, _, x, c, y in parts)
                next_state[i, j, k] = index[nxt]
                next_prob[i, j, k] = math.prod(m.next_prob[x, c, y] for m, _, x, c, y in parts)
                drops[i, j, k] = sum(
                    w * m.drop_penalty * m.drops[x, c, y] for m, w, x, c, y in parts
                )
    return TabularMDP(
        valid=valid,
        next_state=next_state,
        next_prob=next_prob,
        delay=delay,
        power=power,
        drops=drops,
        lam=system.lam,
        drop_penalty=1.0,
    )


@pytest.mark.parametrize(("text", "capacity"), [(TWO, 2), (TWO, 3), (THREE, 2), (GENERAL, 3)])
def test_the_joint_optimum_is_the_product_mdps(text: str, capacity: int) -> None:
    users, weights = users_of(text)
    system = MultiUserSystem(users, weights, capacity=capacity, lam=0.7)
    check = independent_product(system)
    best = policy_iteration(check)
    joint = solve_joint(system)
    assert joint.cost == pytest.approx(-best.gain, rel=1e-9, abs=1e-12)
    budgeted = MultiUserSystem(users, weights, capacity=capacity)
    E = 0.5 * (joint.power + linear_program(check, power_budget=1e9).power)
    for budget in (0.8 * joint.power, E):
        p1 = solve_joint(budgeted, budget)
        lp = linear_program(independent_product(budgeted), power_budget=budget)
        assert p1.cost == pytest.approx(lp.cost, rel=1e-9, abs=1e-12)
        assert p1.multiplier == pytest.approx(lp.multiplier, rel=1e-7, abs=1e-9)
        assert p1.power <= budget * (1 + 1e-9)
    # the capacity binds: one more packet a slot is worth something, or at worst nothing
    looser = solve_joint(MultiUserSystem(users, weights, capacity=capacity + 1, lam=0.7))
    assert looser.cost <= joint.cost + 1e-12


def test_each_user_systems_corners_are_computed_once_a_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A run's setup, reference and scores solve the same users: their curves are computed
    once, and a user system that differs (here in its power costs) gets its own."""
    import sys

    from qgreedyucb import caches

    solvers = sys.modules["qgreedyucb.solve"]  # (the package's name `solve` is a function)
    caches.clear()
    calls: list[int] = []
    real = solvers.tradeoff_curve

    def counted(mdp: TabularMDP) -> object:
        calls.append(mdp.n_states)
        return real(mdp)

    monkeypatch.setattr(solvers, "tradeoff_curve", counted)
    users, weights = users_of(TWO)
    first = solve_decomposed(MultiUserSystem(users, weights, lam=0.7))
    n = len(calls)
    assert n == len(users)
    again = solve_decomposed(MultiUserSystem(users, weights, lam=0.7))
    assert len(calls) == n
    assert (again.cost, again.power) == (first.cost, first.power)
    dearer = tuple(replace(u, power=[2 * p for p in u.as_dict()["power"]]) for u in users)
    solve_decomposed(MultiUserSystem(dearer, weights, lam=0.7))
    assert len(calls) == 2 * n


@pytest.mark.parametrize("text", [TWO, THREE, GENERAL])
def test_the_budget_decomposes_exactly(text: str) -> None:
    users, weights = users_of(text)
    system = MultiUserSystem(users, weights)
    joint_p2 = solve_joint(MultiUserSystem(users, weights, lam=0.7))
    assert solve_decomposed(MultiUserSystem(users, weights, lam=0.7)).cost == pytest.approx(
        joint_p2.cost, rel=1e-9
    )
    fastest = solve_decomposed(MultiUserSystem(users, weights, lam=0.0)).power
    least = solve_decomposed(MultiUserSystem(users, weights, lam=1e6)).power
    product = system.product_mdp()[0]
    converged = 0
    for share in (0.02, 0.3, 0.55, 0.9, 1.2):
        budget = least + share * (fastest - least)
        exact = solve_decomposed(system, budget)
        assert exact.cost == pytest.approx(curve_value(product, budget), rel=1e-9), share
        assert exact.power == pytest.approx(min(budget, fastest), rel=1e-9)
        randomising = [r for r in exact.users if r.get("randomised")]
        assert len(randomising) <= 1
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            lp = solve_joint(system, budget)
        if lp.converged:  # the joint LP's stationary policy reaches the optimum
            converged += 1
            assert exact.cost == pytest.approx(lp.cost, rel=1e-9, abs=1e-12), share
            assert exact.multiplier == pytest.approx(lp.multiplier, rel=1e-7, abs=1e-9), share
        else:  # no stationary policy it finds does: a corner within the budget, said so
            assert lp.cost > exact.cost and lp.power <= budget * (1 + 1e-9), share
            assert lp.optimum == pytest.approx(exact.cost, rel=1e-9)
            assert caught and "time-sharing" in lp.message
    assert converged >= 3


def test_copies_scale_the_decomposition_exactly() -> None:
    users, weights = users_of(THREE)
    one = solve_decomposed(MultiUserSystem(users, weights), 2.0)
    many = solve_decomposed(MultiUserSystem(users * 1000, weights * 1000), 2000.0)
    assert many.cost == pytest.approx(1000 * one.cost, rel=1e-9)
    assert many.multiplier == pytest.approx(one.multiplier, rel=1e-9)
    assert [r["copies"] for r in many.users] == [1000, 1000, 1000]
    assert sum(1 for r in many.users if r.get("randomised")) <= 1


@pytest.mark.parametrize(
    ("make", "text"),
    [
        (lambda: parse_users(""), "users='': an empty list"),
        (lambda: parse_users("B=4,M=2,alpha=0.3,C=2;;B=3"), "user 2 is empty"),
        (lambda: parse_users("B=4,M=2,alpha=0.3,C=2,speed=3"), "'speed': unknown key"),
        (lambda: parse_users("B=4,M=2,alpha=0.3,C=2", copies=0), "copies=0"),
        (lambda: user_system(0, {"buffer": "four", "max_tx": "2"}), "buffer='four'"),
        (lambda: MultiUserSystem(()), "users: an empty list"),
        (lambda: MultiUserSystem(users_of(TWO)[0], capacity=-1), "capacity=-1"),
        (lambda: MultiUserSystem(users_of(TWO)[0], weights=(1.0,)), "weights: 1 weights for 2"),
        (lambda: MultiUserSystem(users_of(TWO)[0], weights=(1.0, -2)), "weights[1]=-2"),
        (lambda: MultiUserSystem(users_of(TWO)[0], lam=-1), "lam=-1"),
        (
            lambda: solve_joint(MultiUserSystem(*users_of(TWO, copies=12))),
            "the product of 24 users has",
        ),
        (
            lambda: solve_decomposed(MultiUserSystem(users_of(TWO)[0], capacity=2)),
            "capacity=2: the decomposition is exact for a power budget alone",
        ),
        (
            lambda: solve_decomposed(MultiUserSystem(users_of(TWO)[0]), -1.0),
            "power_budget=-1.0: must be a finite number >= 0",
        ),
        (
            lambda: solve_joint(MultiUserSystem(users_of(TWO)[0], lam=3.0), 2.0),
            "lam=3.0: has no effect under a power budget",
        ),
    ],
)
def test_bad_input_is_one_line_naming_the_value(make: object, text: str) -> None:
    with pytest.raises(QGreedyUCBError) as caught:
        make()  # type: ignore[operator]
    assert text in str(caught.value) and "\n" not in str(caught.value), str(caught.value)


PAIR = "B=8,M=3,alpha=0.3,C=3,drop_penalty=5; B=6,M=2,alpha=0.4,C=2,drop_penalty=5"


@pytest.mark.parametrize("text", [TWO, THREE, GENERAL, PAIR])
@pytest.mark.parametrize("capacity", [1, 2, 3])
def test_the_bound_is_below_the_optimum_and_the_index_policy_above(
    text: str, capacity: int
) -> None:
    users, weights = users_of(text)
    system = MultiUserSystem(users, weights, capacity=capacity, lam=0.5)
    joint = solve_joint(system).cost
    bound = solve_bound(system)
    for policy in INDEX_POLICIES:
        index = solve_index(system, policy=policy)
        assert bound.cost <= joint + 1e-9 <= index.cost + 2e-9, policy
        assert index.bound == pytest.approx(bound.cost) and index.method == f"index:{policy}"
    assert solve_index(system).method == f"index:{DEFAULT_INDEX}"
    # the bound is the dual function's maximum: no other price gives more
    _, at = relaxation_bound(system)
    for nu in (0.0, 0.5 * at.nu, 2 * at.nu + 1.0):
        r = relaxed(system, nu)
        assert r.cost - nu * capacity <= bound.cost + 1e-9
    free = solve_decomposed(MultiUserSystem(users, weights, lam=0.5)).cost
    if bound.price == 0:  # the capacity does not bind on average: the bound is the free one
        assert bound.cost == pytest.approx(free, rel=1e-9)
    else:
        assert bound.cost > free


def test_an_index_policy_with_room_to_spare_is_each_users_own_optimum() -> None:
    users, weights = users_of(PAIR)
    roomy = MultiUserSystem(users, weights, capacity=5, lam=0.5)  # C_1 + C_2 = 5
    assert solve_index(roomy).cost == pytest.approx(solve_joint(roomy).cost, rel=1e-9)
    assert solve_bound(roomy).cost == pytest.approx(solve_joint(roomy).cost, rel=1e-9)
    # under a budget with room to spare the bound is the exact decomposition, and the index
    # policy (each user on its own optimum at lambda*) is above it and tells its power
    free = MultiUserSystem(users, weights)
    for budget in (2.0, 3.0):
        bound = solve_bound(roomy.__class__(users, weights, capacity=5), power_budget=budget)
        exact = solve_decomposed(free, power_budget=budget)
        assert bound.cost == pytest.approx(exact.cost, rel=1e-9, abs=1e-9)
        assert bound.multiplier == pytest.approx(exact.multiplier, rel=1e-6)
        index = solve_index(MultiUserSystem(users, weights, capacity=5), power_budget=budget)
        assert index.multiplier == pytest.approx(bound.multiplier)
        assert index.converged == (index.power <= budget * (1 + 1e-9))
        if index.converged:
            assert index.cost >= bound.cost - 1e-9
        else:
            assert "above the budget" in index.message
    with pytest.raises(QGreedyUCBError, match="policy='even': unknown index policy"):
        solve_index(roomy, policy="even")
    with pytest.raises(QGreedyUCBError, match="the relaxation bound needs a capacity"):
        solve_bound(MultiUserSystem(users, weights))


@pytest.mark.parametrize("text", [TWO, PAIR, GENERAL])
def test_under_a_budget_the_bound_is_below_the_joint_optimum(text: str) -> None:
    users, weights = users_of(text)
    free = solve_decomposed(MultiUserSystem(users, weights))
    for share in (0.5, 0.8):
        budget = share * free.power
        system = MultiUserSystem(users, weights, capacity=2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the joint LP's documented fallback
            joint = solve_joint(system, power_budget=budget)
        bound = solve_bound(system, power_budget=budget)
        assert bound.cost <= joint.cost + 1e-9
        assert bound.power == pytest.approx(budget, rel=1e-6)
        assert bound.method == "bound" and bound.power_budget == budget


def test_the_decomposition_of_a_user_whose_walk_meets_several_classes() -> None:
    """A user for whom the trade-off walk meets a policy of several recurrent classes (the
    full buffer kept full by sending nothing): the curve comes from the search, and the
    decomposition still equals the joint linear program."""
    users, weights = users_of("B=9,M=1,alpha=0.365,C=1,drop_penalty=5; B=3,M=1,alpha=0.5,C=1")
    free = solve_decomposed(MultiUserSystem(users, weights))
    budget = 0.6 * free.power
    exact = solve_decomposed(MultiUserSystem(users, weights), power_budget=budget)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the joint LP's documented fallback
        joint = solve_joint(MultiUserSystem(users, weights), power_budget=budget)
    best = joint.optimum if joint.optimum is not None else joint.cost
    assert exact.cost == pytest.approx(best, rel=1e-9, abs=1e-9)
