"""Simulation of many users under a joint policy (:mod:`.rules`), compiled.

Every user's arrivals and channel are driven by its own stream of uniforms, a function of
``(seed, user, slot)`` only (SplitMix64 at a per-user key), so every policy sees the same
arrival streams (common random numbers, as the single-queue runner), a run's numbers do not
depend on how runs are spread over workers or machines, and the plain NumPy loop
(:func:`simulate_numpy`) that the compiled kernel is measured against draws the same numbers.
A slot: every user's packets from the rule (under a capacity, one counting pass over the
packets' keys and one pass that sends the ``C_tot`` smallest), then its delay, power, outcome
(the inverse of its law at the user's uniform) and losses. The totals are per user, over the
counted slots (after ``burn_in`` uncounted ones) from an empty system.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ..errors import QGreedyUCBError
from .rules import JointRule, types_of
from .system import MultiUserSystem

_GAMMA = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
MAX_SLOTS = 10**9


@dataclass(frozen=True)
class Plant:
    """The users' systems as padded arrays, one row per distinct (system, weight): successors
    (types, S, A, O), the cumulative law of the outcomes (types, G, O), the context of each
    state, the delay of each state, the power and the packets lost of each pair, the most
    packets allowed in each state, each type's weight and drop penalty, its start state, its
    number of states and the batch size of each outcome."""

    user_type: np.ndarray
    next_state: np.ndarray
    cum_law: np.ndarray
    context: np.ndarray
    delay: np.ndarray
    power: np.ndarray
    lost: np.ndarray
    top: np.ndarray
    weight: np.ndarray
    penalty: np.ndarray
    start: np.ndarray
    n_states: np.ndarray
    batch: np.ndarray


def plant_of(system: MultiUserSystem) -> Plant:
    """The arrays the simulator reads: one copy per distinct user system (a rule with a row
    per user runs on them too: its ranks are read by its own rows, :func:`key_rows`)."""
    firsts, user_type = types_of(system)
    mdps = [system.mdps[i] for i in firsts]
    T = len(mdps)
    S = max(m.n_states for m in mdps)
    A = max(m.n_actions for m in mdps)
    O = max(m.next_state.shape[2] for m in mdps)  # noqa: E741
    exo = [_exogenous(m) for m in mdps]
    G = max(np.atleast_2d(e.law).shape[0] for e in exo)
    nxt = np.zeros((T, S, A, O), dtype=np.int32)
    cum = np.ones((T, G, O))
    ctx = np.zeros((T, S), dtype=np.int32)
    delay = np.zeros((T, S))
    power = np.zeros((T, S, A))
    lost = np.zeros((T, S, A, O))
    top = np.zeros((T, S), dtype=np.int32)
    batch = np.zeros((T, O), dtype=np.int64)
    for t, m in enumerate(mdps):
        sizes = system.users[firsts[t]].outcomes()[0]
        batch[t, : len(sizes)] = sizes
        s, a, o = m.next_state.shape
        nxt[t, :s, :a, :o] = m.next_state
        law = np.atleast_2d(exo[t].law)
        c = np.cumsum(law, axis=1)
        c[:, -1] = 1.0  # the last outcome takes what rounding leaves
        cum[t, : law.shape[0], : law.shape[1]] = c
        ctx[t, :s] = 0 if exo[t].context is None else exo[t].context
        delay[t, :s] = m.delay
        power[t, :s, :a] = m.power
        lost[t, :s, :a, :o] = m.drops
        top[t, :s] = np.asarray(m.valid).sum(axis=1) - 1
    return Plant(
        user_type=user_type,
        next_state=nxt,
        cum_law=cum,
        context=ctx,
        delay=delay,
        power=power,
        lost=lost,
        top=top,
        weight=np.array([system.weights[i] for i in firsts]),
        penalty=np.array([m.drop_penalty for m in mdps]),
        start=np.array([m.start_state for m in mdps], dtype=np.int32),
        n_states=np.array([m.n_states for m in mdps], dtype=np.int64),
        batch=batch,
    )


def _exogenous(mdp: Any) -> Any:
    """A user's outcomes (every QueueSystem MDP has them)."""
    if mdp.exogenous is None:
        raise QGreedyUCBError(f"{mdp.name}: a user needs the queue's exogenous outcomes")
    return mdp.exogenous


@njit(inline="always")
def _mix(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_M2)
    return z ^ (z >> np.uint64(31))


@njit
def _user_keys(seed: int, n_users: int) -> np.ndarray:
    keys = np.empty(n_users, dtype=np.uint64)
    base = _mix(np.uint64(seed) + np.uint64(_GAMMA))
    for n in range(n_users):
        keys[n] = _mix(base ^ _mix(np.uint64(n) + np.uint64(_GAMMA)))
    return keys


@njit(inline="always")
def _uniform(key: np.uint64, t: int) -> float:
    z = _mix(key + np.uint64(t + 1) * np.uint64(_GAMMA))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(inline="always")
def _key(asked: int, j: int, rank: int, n_ranks: int, positive: int) -> int:
    """The sort key of a user's j-th packet, or -1 (not sent)."""
    if j < asked:
        return rank
    if rank < positive:
        return n_ranks + rank
    return -1


@njit(inline="always")
def _table(n: int, t: int, policy_of: Any, switch_user: int, switch_slots: int, to: int) -> int:
    """User n's table in slot t (the time-sharing user's other table in its first slots)."""
    if n == switch_user and t < switch_slots:
        return to
    return policy_of[n]


@njit(inline="always")
def _outcome(u: float, cum: Any, n_outcomes: int) -> int:
    """The outcome of uniform ``u`` under the cumulative law ``cum``: the number of its
    first ``n_outcomes - 1`` entries at or below ``u`` (it does not decrease), counted
    without a branch."""
    o = 0
    for k in range(n_outcomes - 1):
        o += u >= cum[k]
    return o


@njit(cache=True)
def _key_rows(
    user_type: np.ndarray,
    top: np.ndarray,
    requests: np.ndarray,
    tables: np.ndarray,
    ranks: np.ndarray,
    n_ranks: int,
    positive: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Row ``r``: the sort keys of the packets of a user of type ``user_type[r]`` in every
    state on table ``tables[r]`` ranked by ``ranks[r]`` (those with a key, in packet order,
    then ``2 n_ranks + 1``: none) and their number. A slot's cut reads them instead of the
    rule's tables."""
    R = tables.shape[0]
    S = min(requests.shape[1], top.shape[1])
    K = max(1, ranks.shape[2])
    rows = np.full((R, S, K), 2 * n_ranks + 1, dtype=np.int32)
    n_keys = np.zeros((R, S), dtype=np.int32)
    for r in range(R):
        ty = user_type[r]
        for s in range(S):
            asked = requests[tables[r], s]
            c = 0
            for j in range(min(top[ty, s], K)):
                k = _key(asked, j, ranks[r, s, j], n_ranks, positive)
                if k < 0:
                    break
                rows[r, s, c] = k
                c += 1
            n_keys[r, s] = c
    return rows, n_keys


@njit(inline="always")
def _row(n: int, t: int, row_of: Any, switch_user: int, switch_slots: int) -> int:
    """User n's row of keys in slot t (``row_of[n]``; the time-sharing user's other table's
    row, ``row_of[N]``, in its first slots)."""
    if n == switch_user and t < switch_slots:
        return row_of[row_of.shape[0] - 1]
    return row_of[n]


@njit
def _cut(
    t: int,
    state: Any,
    rows: Any,
    n_keys: Any,
    row_of: Any,
    capacity: int,
    switch_user: int,
    switch_slots: int,
    hist: Any,
) -> tuple[int, int]:
    """The slot's cut: the key of the capacity's last packet and how many packets of that
    key are sent (one counting pass over every user's row of keys, all of its length: what is
    not a key falls in the last bin, never read; ``hist`` is left zeroed)."""
    N = state.shape[0]
    top_key = hist.shape[0] - 1
    lo_key = top_key
    hi_key = -1
    K = rows.shape[2]
    for n in range(N):
        r = _row(n, t, row_of, switch_user, switch_slots)
        s = state[n]
        for j in range(K):
            hist[rows[r, s, j]] += 1
        if n_keys[r, s] > 0:
            lo_key = min(lo_key, rows[r, s, 0])
            hi_key = max(hi_key, rows[r, s, n_keys[r, s] - 1])
    kstar = top_key
    left = 0
    total = 0
    for k in range(lo_key, hi_key + 1):
        if total + hist[k] >= capacity:
            kstar = k
            left = capacity - total
            break
        total += hist[k]
    hist[lo_key : hi_key + 1] = 0
    hist[top_key] = 0
    return kstar, left


@njit(inline="always")
def _packets(row: Any, kstar: int, left: int) -> tuple[int, int]:
    """A user's packets under the cut (keys below ``kstar`` all, at ``kstar`` while ``left``
    lasts), and what is left at the cut. A row's keys do not decrease (:func:`key_rows`), so
    counting them is taking them in order, without a branch."""
    below = 0
    at = 0
    for j in range(row.shape[0]):
        below += row[j] < kstar
        at += row[j] == kstar
    take = min(at, left)
    return below + take, left - take


@njit(cache=True)
def _run(
    keys: np.ndarray,
    t_from: int,
    t_to: int,
    burn: int,
    state: np.ndarray,
    d_sum: np.ndarray,
    p_sum: np.ndarray,
    l_sum: np.ndarray,
    sent: np.ndarray,
    arrived: np.ndarray,
    user_type: np.ndarray,
    nxt: np.ndarray,
    cum: np.ndarray,
    ctx: np.ndarray,
    delay: np.ndarray,
    power: np.ndarray,
    lost: np.ndarray,
    top: np.ndarray,
    start: np.ndarray,
    batch: np.ndarray,
    requests: np.ndarray,
    policy_of: np.ndarray,
    rows: np.ndarray,
    n_keys: np.ndarray,
    row_of: np.ndarray,
    n_ranks: int,
    capacity: int,
    switch_user: int,
    switch_slots: int,
    switch_policy: int,
    joint: np.ndarray,
    strides: np.ndarray,
    seen: np.ndarray,
) -> None:
    """Slots ``t_from .. t_to - 1`` (counted from ``burn`` on), the users' states and sums
    carried in the arrays given (so that a run in pieces is the run in one); ``seen``, (N, O)
    or empty, counts every user's outcomes (what a learner that estimates the laws reads);
    under a capacity, the users' packets are cut by their rows of keys (:func:`_key_rows`)."""
    N = user_type.shape[0]
    O = nxt.shape[3]  # noqa: E741
    hist = np.zeros(2 * n_ranks + 2, dtype=np.int64)
    use_joint = joint.shape[0] > 0
    counting = seen.shape[0] > 0
    for t in range(t_from, t_to):
        counted = t >= burn
        kstar = 2 * n_ranks + 1  # every packet with a key is sent
        left = 0
        joint_s = 0
        if use_joint:
            for n in range(N):
                joint_s += state[n] * strides[n]
        elif capacity >= 0:
            kstar, left = _cut(
                t, state, rows, n_keys, row_of, capacity, switch_user, switch_slots, hist
            )
        for n in range(N):
            ty = user_type[n]
            s = state[n]
            if use_joint:
                c = joint[joint_s, n]
            elif capacity >= 0:
                c, left = _packets(rows[_row(n, t, row_of, switch_user, switch_slots), s],
                                   kstar, left)  # fmt: skip
            else:
                c = requests[_table(n, t, policy_of, switch_user, switch_slots, switch_policy), s]
            o = _outcome(_uniform(keys[n], t), cum[ty, ctx[ty, s]], O)
            if counting:
                seen[n, o] += 1
            if counted:
                d_sum[n] += delay[ty, s]
                p_sum[n] += power[ty, s, c]
                sent[n] += c
                l_sum[n] += lost[ty, s, c, o]
                arrived[n] += batch[ty, o]
            state[n] = nxt[ty, s, c, o]


def _splitmix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_M2)
    return z ^ (z >> np.uint64(31))


def _numpy_keys(seed: int, n_users: int) -> np.ndarray:
    with np.errstate(over="ignore"):
        base = _splitmix(np.array([seed], dtype=np.uint64) + np.uint64(_GAMMA))
        users = _splitmix(np.arange(n_users, dtype=np.uint64) + np.uint64(_GAMMA))
        return _splitmix(base ^ users)


def simulate_numpy(
    plant: Plant, rule: JointRule, slots: int, seed: int, burn_in: int = 0
) -> tuple[np.ndarray, ...]:
    """The same simulation as the compiled kernel, a plain NumPy loop over the slots
    (vectorised over the users; the capacity by a stable sort of the packets' keys): what
    the kernel's speed is measured against, and its reference in the tests."""
    N = len(plant.user_type)
    ty = plant.user_type.astype(np.int64)
    keys = _numpy_keys(seed, N)
    state = plant.start[ty].astype(np.int64)
    d_sum, p_sum, l_sum = np.zeros(N), np.zeros(N), np.zeros(N)
    sent = np.zeros(N, dtype=np.int64)
    arrived = np.zeros(N, dtype=np.int64)
    C = plant.power.shape[2] - 1
    j = np.arange(max(C, 1))
    O = plant.next_state.shape[3]  # noqa: E741
    if rule.joint is not None:
        strides = _strides(plant, rule)
    for t in range(burn_in + slots):
        top = plant.top[ty, state]
        if rule.joint is not None:
            c = rule.joint[state @ strides].astype(np.int64)
        else:
            p = rule.policy_of.astype(np.int64)
            if rule.switch[0] >= 0 and t < burn_in + _switch_slots(rule, slots):
                p = p.copy()
                p[rule.switch[0]] = rule.switch[2]
            asked = rule.requests[p, state].astype(np.int64)
            if rule.capacity < 0:
                c = asked
            else:
                rank = rule.ranks[rule.user_type, state][:, : len(j)].astype(np.int64)
                key = np.where(
                    j[None, :] < asked[:, None],
                    rank,
                    np.where(rank < rule.positive, rule.n_ranks + rank, -1),
                )
                key = np.where(j[None, :] < top[:, None], key, -1)
                # a packet after one without a key has none either
                key = np.where(np.minimum.accumulate(key, axis=1) < 0, -1, key)
                flat = np.where(key.ravel() < 0, np.iinfo(np.int64).max, key.ravel())
                order = np.argsort(flat, kind="stable")[: rule.capacity]
                order = order[flat[order] != np.iinfo(np.int64).max]
                c = np.bincount(order // len(j), minlength=N)
        with np.errstate(over="ignore"):
            z = _splitmix(keys + np.uint64(t + 1) * np.uint64(_GAMMA))
        u = (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
        cum = plant.cum_law[ty, plant.context[ty, state]]
        o = np.minimum((u[:, None] >= cum).sum(axis=1), O - 1)
        if t >= burn_in:
            d_sum += plant.delay[ty, state]
            p_sum += plant.power[ty, state, c]
            sent += c
            l_sum += plant.lost[ty, state, c, o]
            arrived += plant.batch[ty, o]
        state = plant.next_state[ty, state, c, o].astype(np.int64)
    return d_sum, p_sum, l_sum, sent, arrived


def _strides(plant: Plant, rule: JointRule) -> np.ndarray:
    sizes = plant.n_states[plant.user_type]
    strides = np.ones(len(sizes), dtype=np.int64)
    for n in range(len(sizes) - 2, -1, -1):
        strides[n] = strides[n + 1] * sizes[n + 1]
    return strides


def _switch_slots(rule: JointRule, slots: int) -> int:
    return round(rule.switch[1] * slots) if rule.switch[0] >= 0 else 0


CHUNK_USER_SLOTS = 1 << 22  # a piece of a run between two progress reports (about 0.2 s)


def simulate_once(
    plant: Plant,
    rule: JointRule,
    slots: int,
    seed: int,
    burn_in: int = 0,
    carry: dict[str, Any] | None = None,
    report: bool = True,
) -> tuple[np.ndarray, ...]:
    """One seed through the compiled kernel: per user, the sums over the slots of its
    delay, power and packets lost, the packets it was sent and the packets that arrived.
    The run goes in pieces of about :data:`CHUNK_USER_SLOTS` user-slots, each reported to
    the progress of the pool it runs in (:func:`~qgreedyucb.parallel.tick`).

    ``carry`` continues a run: it holds the users' states, sums and slot (``"t"``) and,
    with ``"seen"`` (N, O), counts their outcomes; a run continued in pieces to slot T is the
    run of T slots, each piece on its own rule (a learner's plans). ``report=False``: no
    progress reported (the run is a part of another that reports its own)."""
    from ..parallel import tick

    N = len(plant.user_type)
    joint = rule.joint if rule.joint is not None else np.zeros((0, 1), dtype=np.int32)
    strides = _strides(plant, rule) if rule.joint is not None else np.zeros(1, dtype=np.int64)
    carry = start_carry(plant, seed) if carry is None else carry
    keys, state, sums, counts = carry["keys"], carry["state"], carry["sums"], carry["counts"]
    seen = carry.get("seen", _NOT_COUNTED)
    begin = int(carry["t"])
    total = begin + int(burn_in) + int(slots)
    chunk = max(1, CHUNK_USER_SLOTS // max(N, 1))
    tables = (plant.user_type, plant.next_state, plant.cum_law, plant.context, plant.delay,
              plant.power, plant.lost, plant.top, plant.start, plant.batch, rule.requests,
              rule.policy_of, *key_rows(plant, rule), int(rule.n_ranks),
              int(rule.capacity), int(rule.switch[0]),
              begin + int(burn_in) + _switch_slots(rule, slots), int(rule.switch[2]), joint,
              strides, seen)  # fmt: skip
    for t in range(begin, total, chunk):
        end = min(t + chunk, total)
        _run(keys, t, end, begin + int(burn_in), state, *sums, *counts, *tables)  # type: ignore[call-arg]
        if report:
            tick(end - t)
    carry["t"] = total
    return (*sums, *counts)


_NOT_COUNTED = np.zeros((0, 1), dtype=np.int64)
_NO_ROWS = (np.zeros((1, 1, 1), dtype=np.int32), np.zeros((1, 1), dtype=np.int32),
            np.zeros(1, dtype=np.int32))  # fmt: skip


def key_rows(plant: Plant, rule: JointRule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Under a capacity, the keys in every state of each distinct kind of user (its row of
    the plant, ``plant.user_type``; its row of the rule's ranks, ``rule.user_type``; its
    table) (:func:`_key_rows`), and the row of each user, then of the time-sharing user's
    other table; else placeholders. A rule with a row per user (a learner's) runs on
    the plant of the users' distinct systems, and an index rule's rows are as few as its
    kinds of user at any N."""
    if rule.capacity < 0 or rule.joint is not None:
        return _NO_ROWS
    who, _, other = rule.switch
    kinds = np.stack([plant.user_type, rule.user_type, rule.policy_of], axis=1)
    n = max(who, 0)  # the last row: the time-sharing user's other table (any user's if none)
    kinds = np.vstack([kinds, [[plant.user_type[n], rule.user_type[n],
                                other if who >= 0 else rule.policy_of[n]]]])  # fmt: skip
    distinct, row_of = np.unique(kinds, axis=0, return_inverse=True)
    row_of = row_of.reshape(-1).astype(np.int32)
    rows = _key_rows(distinct[:, 0].astype(np.int32), plant.top, rule.requests,
                     distinct[:, 2].astype(np.int32), rule.ranks[distinct[:, 1]],
                     int(rule.n_ranks), int(rule.positive))  # fmt: skip
    if np.any(np.diff(rows[0], axis=2) < 0):
        raise QGreedyUCBError(
            "rule.ranks: a user's packets must not gain in rank along its queue (a later "
            "packet is sent only after the earlier ones); build the ranks with rank_tables"
        )
    return (*rows, row_of)


def start_carry(plant: Plant, seed: int) -> dict[str, Any]:
    """A run's state at slot 0 for :func:`simulate_once`: every user's stream and start
    state, zero sums."""
    N = len(plant.user_type)
    return {
        "t": 0,
        "keys": _user_keys(int(seed), N),
        "state": plant.start[plant.user_type].astype(np.int32),
        "sums": [np.zeros(N), np.zeros(N), np.zeros(N)],
        "counts": [np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64)],
    }
