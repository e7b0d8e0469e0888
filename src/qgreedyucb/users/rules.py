"""Joint policies of the multi-user system as the simulator and the exact evaluation read them.

A :class:`JointRule` says what every user is sent in a slot from every user's state. It is
one of three kinds:

* **per-user tables** (``capacity`` None): user ``n`` in state ``s`` is sent
  ``requests[policy_of[n], s]`` packets (the decomposed budget policy: each copy of a group
  on its corner, the copies that switch on the other corner, and the one that randomises
  time-sharing the two: the first ``share`` of the slots on one corner, the rest on the other);
* **an index allocation** (``capacity`` given): every user first asks for its table's
  ``requests`` (its relaxed optimum for ``"relaxed"``, nothing for ``"marginal"``), and then for
  further packets of positive marginal index; the slot's ``C_tot`` packets go to the asked
  packets first, then to the largest indices, ties to the lower user and the earlier packet
  (see :func:`allocate`);
* **a joint table** (``joint``): the packets of every user in every joint state (the product
  MDP's policy, for small N).

A user's k-th packet is ranked by the smallest of its first k marginal indices (a packet is
worth no more than the one before it is sent), so the packets of one user are taken in order
and the allocation is one sort. On small N an index policy is evaluated exactly on the product
chain (:func:`solve_index`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from .index import DEFAULT_INDEX, relaxation_bound
from .system import MultiUserSystem


@dataclass(frozen=True)
class JointRule:
    """A joint policy (see the module text).

    Attributes:
        name: ``"relaxed"``, ``"marginal"``, ``"decompose"`` or ``"joint"``.
        user_type: (N,) the distinct system (with its weight) of each user, in the order of
            first appearance.
        requests: (P, S_max) packets asked by each per-user table in each state.
        policy_of: (N,) the table of each user.
        ranks: (types, S_max, C_max) rank of each user's k-th packet (0: the most valuable),
            ``n_ranks`` where it is not allowed.
        n_ranks: the number of distinct ranks; ranks below ``positive`` are worth sending.
        capacity: C_tot, or -1 (none).
        switch: (user, share, table): the one user that time-shares (the first ``share`` of
            the slots on ``table``), or (-1, 0, 0).
        joint: (S_product, N) packets of every user in every joint state, or None.
        price: the packet price the indices were built at (index rules), else None.
        multiplier: under a power budget, the price of power the rule was built at (the
            bound's lambda* for an index rule), else None.
    """

    name: str
    user_type: np.ndarray
    requests: np.ndarray
    policy_of: np.ndarray
    ranks: np.ndarray
    n_ranks: int
    positive: int
    capacity: int
    switch: tuple[int, float, int] = (-1, 0.0, 0)
    joint: np.ndarray | None = None
    price: float | None = None
    multiplier: float | None = None


def types_of(system: MultiUserSystem) -> tuple[list[int], np.ndarray]:
    """The first user of every distinct (system, weight), and each user's type
    (:meth:`MultiUserSystem.distinct`)."""
    return system.distinct()


def _shapes(system: MultiUserSystem, firsts: list[int]) -> tuple[int, int]:
    mdps = [system.mdps[i] for i in firsts]
    return max(m.n_states for m in mdps), max(m.n_actions for m in mdps) - 1


def _no_ranks(system: MultiUserSystem, firsts: list[int]) -> tuple[np.ndarray, int, int]:
    S, C = _shapes(system, firsts)
    return np.zeros((len(firsts), S, max(C, 1)), dtype=np.int32), 0, 0


def rank_tables(indices: list[np.ndarray], S: int, C: int) -> tuple[np.ndarray, int, int]:
    """The ranks of every type's packets from its marginal indices (a list of (S_t, C_t)
    arrays, ``-inf`` where not allowed): each packet valued at the least of its user's
    indices so far, the values ranked from the largest; and how many ranks are positive."""
    worth = [np.minimum.accumulate(t, axis=1) for t in indices]
    finite = np.concatenate([w[np.isfinite(w)] for w in worth] + [np.zeros(0)])
    values = np.unique(finite)[::-1]  # largest first
    n = len(values)
    positive = int(np.count_nonzero(values > 0))
    ranks = np.full((len(indices), S, max(C, 1)), n, dtype=np.int32)
    for t, w in enumerate(worth):
        where = np.isfinite(w)
        r = np.searchsorted(-values, -w[where])  # values descending: rank of each
        block = np.full(w.shape, n, dtype=np.int32)
        block[where] = r
        ranks[t, : w.shape[0], : w.shape[1]] = block
    return ranks, n, positive


def index_policy(system: MultiUserSystem, policy: str = DEFAULT_INDEX) -> tuple[float, dict]:
    """The index policy's exact average cost on the product chain (small N), with the
    relaxation bound and the price it was built at."""
    from ..solve import evaluate

    rule = index_rule(system, policy)
    bound, _ = relaxation_bound(system)
    product, _ = system.product_mdp()
    sol = evaluate(product, joint_actions(system, rule, product.n_states))
    return -sol.gain, {"bound": bound, "price": rule.price, "solution": sol}


def joint_actions(system: MultiUserSystem, rule: JointRule, n_states: int) -> np.ndarray:
    """The product MDP's action in each of its ``n_states`` joint states under an allocated
    rule (:func:`allocate`, state by state)."""
    tops = [np.asarray(m.valid).sum(axis=1) - 1 for m in system.mdps]
    chosen = np.empty(n_states, dtype=np.int64)
    for s in range(n_states):
        states = system.user_states(s)
        top = tuple(int(t[x]) for t, x in zip(tops, states, strict=True))
        chosen[s] = system.joint_action(allocate(rule, states, top))
    return chosen


def at_budget(system: MultiUserSystem, power_budget: float) -> tuple[MultiUserSystem, float]:
    """The system priced at the lambda* of its relaxation bound under ``power_budget``
    (:func:`~.index.budget_bound`): an index policy under a budget is the index policy at that
    price. Its power meets the budget on average as N grows (the law of large numbers); at
    small N it may use more or less, and the answer says how much."""
    from dataclasses import replace

    from .exact import _budget, _check_lam
    from .index import budget_bound

    _check_lam(system)
    _, lam, _, _ = budget_bound(system, _budget(power_budget))
    return replace(system, lam=lam), lam


def solve_index(
    system: MultiUserSystem, power_budget: float | None = None, policy: str = DEFAULT_INDEX
) -> Any:
    """The index policy's exact averages on the product chain (small N), with the bound.
    Under a power budget, the index policy at the bound's lambda* (:func:`at_budget`): its
    ``cost`` is then the weighted delay and drop cost, and ``converged`` says whether its
    power is within the budget."""
    from ..solve import evaluate
    from .exact import UsersAnswer, _with_drops
    from .index import solve_bound

    lam = None
    priced = system
    if power_budget is not None:
        priced, lam = at_budget(system, power_budget)
    cost, info = index_policy(priced, policy)
    sol = info["solution"]
    product, lost = priced.product_mdp()
    packets = evaluate(_with_drops(product, lost), sol.policy, bias=False)
    within, message, bound = True, "", info["bound"]
    if power_budget is not None:
        cost = float(sol.delay + sol.drops)
        bound = solve_bound(system, power_budget).cost
        within = float(sol.power) <= float(power_budget) * (1 + 1e-9)
        if not within:
            message = (
                f"the index policy at lambda* = {lam:.6g} uses power {float(sol.power):.6g}, "
                f"above the budget {float(power_budget):g} (at small N the bound's price "
                "meets the budget only on average over the relaxed users)"
            )
    return UsersAnswer(
        method=f"index:{policy}",
        cost=cost,
        delay=float(sol.delay),
        drop_cost=float(sol.drops),
        drops=float(packets.drops),
        power=float(sol.power),
        power_budget=None if power_budget is None else float(power_budget),
        multiplier=lam,
        price=info["price"],
        bound=bound,
        policy=np.asarray(sol.policy),
        converged=within,
        message=message,
    )


def index_rule(system: MultiUserSystem, policy: str) -> JointRule:
    """The index policy ``policy`` (:data:`~.index.INDEX_POLICIES`) of a system with a
    capacity, built from the relaxed problem at the optimal packet price."""
    from .index import INDEX_POLICIES, index_tables, relaxation_bound, relaxed_split

    if policy not in INDEX_POLICIES:
        raise QGreedyUCBError(
            f"policy={policy!r}: unknown index policy; allowed: {', '.join(INDEX_POLICIES)}"
        )
    if system.capacity is None:
        raise QGreedyUCBError("capacity: an index policy allocates a capacity; give one")
    firsts, user_type = types_of(system)
    S, C = _shapes(system, firsts)
    _, at = relaxation_bound(system)
    tables = index_tables(system, at, firsts)
    if policy == "longest":
        tables = [_longest(system, n, table) for n, table in zip(firsts, tables, strict=True)]
    ranks, n_ranks, positive = rank_tables(tables, S, C)
    if policy in ("marginal", "longest"):
        requests = np.zeros((1, S), dtype=np.int32)
        policy_of = np.zeros(system.n_users, dtype=np.int32)
    else:
        requests, policy_of = relaxed_split(system, firsts, user_type, S)
    return JointRule(
        name=policy,
        user_type=user_type,
        requests=requests,
        policy_of=policy_of,
        ranks=ranks,
        n_ranks=n_ranks,
        positive=positive,
        capacity=int(system.capacity),
        price=at.nu,
    )


def _longest(system: MultiUserSystem, n: int, marginal: np.ndarray) -> np.ndarray:
    """The packets worth sending (positive marginal index, in order), valued by the
    weighted delay of the queue they leave: the longest queues first, evenly."""
    user, w = system.users[n], system.weights[n]
    q = np.asarray(user.state_parts(np.arange(marginal.shape[0]))[0], dtype=float)
    left = q[:, None] - np.arange(marginal.shape[1])[None, :]  # the queue before the packet
    worth = np.minimum.accumulate(marginal, axis=1) > 0
    return np.where(worth, w * left / user.mean_arrivals, -np.inf)


def decomposed_rule(system: MultiUserSystem, answer: Any) -> JointRule:
    """The per-user tables of a decomposition (:func:`~.exact.solve_decomposed`): each copy
    on its group's corner, the copies that switch whole on the other, the one that
    randomises time-sharing the two."""
    firsts, user_type = types_of(system)
    S, _ = _shapes(system, firsts)
    from .index import _deterministic

    tables: list[np.ndarray] = []
    policy_of = np.empty(system.n_users, dtype=np.int32)
    switch = (-1, 0.0, 0)
    members: dict[int, list[int]] = {}
    for n, t in enumerate(user_type):
        members.setdefault(int(t), []).append(n)
    by_first = {row["first_user"]: row for row in answer.users}
    for t, first in enumerate(firsts):
        row = by_first[first]
        here = len(tables)
        tables.append(_deterministic(row["policy"]))
        policy_of[members[t]] = here
        if "other" in row:
            there = len(tables)
            tables.append(_deterministic(row["other"]["policy"]))
            whole = int(row["switched_whole"])
            policy_of[members[t][:whole]] = there
            if row["randomised"] > 0 and whole < len(members[t]):
                switch = (members[t][whole], float(row["randomised"]), there)
    requests = np.zeros((len(tables), S), dtype=np.int32)
    for p, table in enumerate(tables):
        requests[p, : len(table)] = table
    ranks, _, _ = _no_ranks(system, firsts)
    return JointRule(
        name="decompose",
        user_type=user_type,
        requests=requests,
        policy_of=policy_of,
        ranks=ranks,
        n_ranks=0,
        positive=0,
        capacity=-1,
        switch=switch,
    )


def joint_rule(system: MultiUserSystem, policy: np.ndarray) -> JointRule:
    """A policy of the product MDP (deterministic: (S_product,) joint actions, or (S, A)
    probabilities with one action each) as every user's packets in every joint state."""
    policy = np.asarray(policy)
    if policy.ndim == 2:
        if not np.all((policy == 0) | (policy == 1)):
            raise QGreedyUCBError("policy: a randomised joint policy cannot be simulated here")
        policy = policy.argmax(axis=1)
    firsts, user_type = types_of(system)
    sizes = [m.n_actions for m in system.mdps]
    table = np.empty((len(policy), system.n_users), dtype=np.int32)
    a = policy.astype(np.int64)
    for n in reversed(range(system.n_users)):
        a, table[:, n] = np.divmod(a, sizes[n])
    S, _ = _shapes(system, firsts)
    ranks, _, _ = _no_ranks(system, firsts)
    return JointRule(
        name="joint",
        user_type=user_type,
        requests=np.zeros((1, S), dtype=np.int32),
        policy_of=np.zeros(system.n_users, dtype=np.int32),
        ranks=ranks,
        n_ranks=0,
        positive=0,
        capacity=-1,
        joint=table,
    )


def packet_keys(rule: JointRule, n: int, s: int, top: int, slot_share: bool = False) -> list[int]:
    """The sort keys of user ``n``'s packets in state ``s`` (``top = min(q, C)``), in order:
    its asked packets by rank, then its packets of positive index by ``n_ranks + rank``; a
    packet without a key is not sent."""
    p = int(rule.policy_of[n])
    if slot_share:
        p = rule.switch[2]
    asked = int(rule.requests[p, s])
    t = int(rule.user_type[n])
    keys = []
    for j in range(top):
        r = int(rule.ranks[t, s, j]) if rule.n_ranks else 0
        if j < asked:
            keys.append(r)
        elif rule.n_ranks and r < rule.positive:
            keys.append(rule.n_ranks + r)
        else:
            break
    return keys


def allocate(rule: JointRule, states: tuple[int, ...], tops: tuple[int, ...]) -> list[int]:
    """The packets every user is sent in one slot (the reference the compiled simulator is
    tested against): per-user tables as they are; under a capacity, the ``C_tot`` packets of
    smallest key, ties to the lower user and its earlier packet."""
    if rule.joint is not None:
        raise QGreedyUCBError("rule: a joint table is read by joint state, not allocated")
    if rule.capacity < 0:
        return [int(rule.requests[rule.policy_of[n], s]) for n, s in enumerate(states)]
    packets = [
        (key, n, j)
        for n, (s, top) in enumerate(zip(states, tops, strict=True))
        for j, key in enumerate(packet_keys(rule, n, s, top))
    ]
    packets.sort()
    sent = [0] * len(states)
    for _, n, _ in packets[: rule.capacity]:
        sent[n] += 1
    return sent
