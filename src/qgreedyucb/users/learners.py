"""The compiled loops that learn many users at once: N users a slot, one shared price.

Every user runs a single-queue learner on its own queue, in the learner's constrained form
(:class:`~qgreedyucb.learn.constrained.ModelFreeForm`: a delay table and a resource table
under one greedy policy on ``delay + price * resource``), built from the learner's own
``kernels`` as the single queue's form is, so every model-free learner runs here unchanged.
One price, updated once a slot from all the users by a rule of the single queue
(:func:`~qgreedyucb.learn.constrained.multiplier_update`: ``pid``, ``queue``, ``dual``, or
``fixed``), prices the resource for all of them:

* under a power budget (or a price of power), the resource is power and the price is
  lambda_t, learned from the power per user against ``E / N``;
* under a capacity, the resource is packets and the price is nu_t, learned from the packets
  the users ask for, per user, against ``C_tot / N`` (the delay table then carries the
  system's price of power).

Under a capacity a slot has three passes: every user asks (its greedy action at the prices),
the slot's ``C_tot`` packets are cut (:func:`_cut`: the asked packets first, then the
unasked ones worth sending, each packet worth the least of its user's first marginal values
``V(s, j + 1) - V(s, j)`` of the table it acts on, largest first, ties to the lower user),
then every user moves and learns from the packets it was sent. ``wiql`` (Whittle-index
Q-learning, Biswas et al. 2021, for many packets a slot) asks for nothing but its exploration
draws and is sent by its learned marginal values alone.

The users' arrivals are the simulator's (:mod:`.simulator`: a stream per user, a function of
``(seed, user, slot)``), so a learner and the exact policies it is scored against see the same
arrivals. ``table_of[n]`` is user n's table: its own, or with pooling its type's (copies of
one system share a table). The tables are flat, one row per (table, state), so the learner's
own compiled code, written for one queue's (S, A) tables, reads them unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from ..caches import process_cache
from ..learn.common import PLAIN, ix
from ..learn.constrained import (
    COMBINED,
    RECORDED,
    REPLAYED,
    S_LAMBDA,
    S_SMOOTHED,
    multiplier_update,
)
from ..learn.kernel import cached_module, loop_jit
from ..learn.rng import randint, uniform
from .simulator import _outcome, _uniform

NU_SMOOTHING = 1e-3  # wiql: weight of the newest cut in its reported price


@njit(inline="always")
def _kth_largest(buf, m, k):
    """The k-th largest of ``buf[:m]`` (1 <= k <= m), reordering it (Hoare's selection)."""
    lo = 0
    hi = m - 1
    target = k - 1
    while lo < hi:
        pivot = buf[ix((lo + hi) >> 1)]
        i = lo
        j = hi
        while i <= j:
            while buf[ix(i)] > pivot:
                i += 1
            while buf[ix(j)] < pivot:
                j -= 1
            if i <= j:
                x = buf[ix(i)]
                buf[ix(i)] = buf[ix(j)]
                buf[ix(j)] = x
                i += 1
                j -= 1
        if target <= j:
            hi = j
        elif target >= i:
            lo = i
        else:
            break
    return buf[ix(target)]


@njit(inline="always")
def _worth(V, s, j, prev):
    """The worth of a user's packet ``j`` (0-based) in state ``s``: the least of its first
    ``j + 1`` marginal values of ``V`` (``prev``: packet ``j - 1``'s)."""
    w = V[ix(s), ix(j + 1)] - V[ix(s), ix(j)]
    if j > 0 and prev < w:
        w = prev
    return w


@njit(inline="always")
def _where(j, w, first, asked, over):
    """Where a user's packet ``j`` of worth ``w`` is: 0 before its candidates (asked, and
    the capacity does not bind), 1 a candidate, 2 past them."""
    where = 1
    if j < first:
        where = 0
    elif (over and j >= asked) or (not over and w <= 0.0):
        where = 2
    return where


@njit(inline="always")
def _gather(state, user_type, table_of, S, top, acted, asked, buf, over):
    """The worths of the packets the cut chooses among, into ``buf``; their number."""
    m = 0
    for n in range(state.shape[0]):
        ty = user_type[ix(n)]
        s = state[ix(n)]
        row = table_of[ix(n)] * S + s
        w = 0.0
        first = 0 if over else asked[ix(n)]
        for j in range(top[ix(ty), ix(s)]):
            w = _worth(acted, row, j, w)
            where = _where(j, w, first, asked[ix(n)], over)
            if where == 2:
                break
            if where == 1:
                buf[ix(m)] = w
                m += 1
    return m


@njit(inline="always")
def _cut(state, user_type, table_of, S, top, acted, asked, buf, capacity):
    """The packets every user is sent under the capacity, written over ``asked``: the asked
    packets first (if they are more than the capacity, those worth most), then the unasked
    ones of positive worth, largest first; ties to the lower user. Returns the worth of the
    last packet sent when the capacity cuts some away (else 0)."""
    N = state.shape[0]
    total = 0
    for n in range(N):
        total += asked[ix(n)]
    over = total >= capacity
    m = _gather(state, user_type, table_of, S, top, acted, asked, buf, over)
    room = capacity if over else capacity - total
    thr = -np.inf  # every candidate is sent
    ties = 0
    if m > room:
        thr = 0.0
        if room > 0:
            thr = _kth_largest(buf, m, room)
        above = 0
        for q in range(m):
            if buf[ix(q)] > thr:
                above += 1
        ties = room - above  # candidates at the threshold sent, lower users first
    for n in range(N):
        ty = user_type[ix(n)]
        s = state[ix(n)]
        row = table_of[ix(n)] * S + s
        w = 0.0
        first = 0 if over else asked[ix(n)]
        c = first
        for j in range(top[ix(ty), ix(s)]):
            w = _worth(acted, row, j, w)
            where = _where(j, w, first, asked[ix(n)], over)
            if where == 2 or (where == 1 and (room <= 0 or w < thr or (w == thr and ties <= 0))):
                break
            if where == 1:
                ties -= 1 if w == thr else 0
                c += 1
        asked[ix(n)] = c
    return thr if m > room else 0.0


@process_cache
def priced_loop(algo: Any, capped: bool) -> Any:
    """The loop of a model-free learner (``algo``, an :class:`~.learn.common.Algorithm` with
    ``kernels``) on every user, in its constrained form, with one shared price; ``capped``:
    under a capacity (three passes a slot), else a power budget or price (one pass).
    Compiled once a machine (:func:`_compiled`)."""
    return _compiled(("priced", algo.name, capped), _priced(algo, capped))


def _priced(algo: Any, capped: bool) -> Any:
    """The plain-Python source of :func:`priced_loop`."""
    base_act, _ = algo.kernels(COMBINED)
    _, delay_update = algo.kernels(RECORDED)
    _, power_update = algo.kernels(REPLAYED)
    rule = multiplier_update(0)

    def advance(t_from, t_to, keys, state, user_type, table_of, S, nxt, cum, ctx, delay, power,
                lost, cost, resource, top, Q, T, counts, scalars, Qp, Tp, counts_p, scalars_p,
                acted, params, params_p, valid, n_valid, reads, count, st, mparams, rngs, sums,
                capacity, asked, buf):  # fmt: skip
        """Slots ``t_from .. t_to - 1``: every array is updated in place, so that a run in
        pieces is the run in one. The tables are flat, (tables * S, A): user n in state s
        is at row ``table_of[n] * S + s``, so the learner's own code reads them as it reads
        one queue's."""
        N = state.shape[0]
        O = nxt.shape[3]  # noqa: E741
        work = ((Qp, Tp), st)
        for t in range(t_from, t_to):
            step = t + 1
            used = 0.0
            if capped:
                for n in range(N):
                    i = table_of[ix(n)]
                    a = base_act(i * S + state[ix(n)], step, Q, T, counts, scalars[ix(i)], valid,
                                 n_valid, params[ix(i)], work, rngs[ix(n)])  # fmt: skip
                    asked[ix(n)] = a
                    used += a
                _cut(state, user_type, table_of, S, top, acted, asked, buf, capacity)
            for n in range(N):
                i = table_of[ix(n)]
                ty = user_type[ix(n)]
                s = state[ix(n)]
                row = i * S + s
                rng, par, sc = rngs[ix(n)], params[ix(i)], scalars[ix(i)]
                if capped:
                    c = asked[ix(n)]
                else:
                    c = base_act(row, step, Q, T, counts, sc, valid, n_valid, par, work, rng)
                o = _outcome(_uniform(keys[ix(n)], t), cum[ix(ty), ix(ctx[ix(ty), ix(s)])], O)
                s2 = nxt[ix(ty), ix(s), ix(c), ix(o)]
                p = resource[ix(ty), ix(s), ix(c)]
                count[0] = 0
                delay_update(row, c, o, -cost[ix(ty), ix(s), ix(c), ix(o)], i * S + s2, step, Q,
                             T, counts, sc, valid, n_valid, par, ((Qp, Tp), st, reads, count),
                             rng)  # fmt: skip
                count[0] = 0
                power_update(row, c, o, -p, i * S + s2, step, Qp, Tp, counts_p,
                             scalars_p[ix(i)], valid, n_valid, params_p[ix(i)],
                             ((Q, T), st, reads, count), rng)  # fmt: skip
                if not capped:
                    used += p
                sums[0, ix(n)] += delay[ix(ty), ix(s)]
                sums[1, ix(n)] += power[ix(ty), ix(s), ix(c)]
                sums[2, ix(n)] += lost[ix(ty), ix(s), ix(c), ix(o)]
                sums[3, ix(n)] += c
                state[ix(n)] = s2
            st[S_LAMBDA] = rule(used / N, step, st, mparams)

    return advance


@process_cache
def wiql_loop(epsilon_index: int) -> Any:
    """Whittle-index Q-learning on every user: RVI Q-learning of each user's own table on its
    cost, the capacity given by the learned marginal values (:func:`_cut`, nothing asked but
    an exploration draw: with chance ``params[epsilon_index]`` a uniform valid action).
    Compiled once a machine (:func:`_compiled`)."""
    return _compiled(("wiql", epsilon_index), _wiql(epsilon_index))


def _wiql(epsilon_index: int) -> Any:
    """The plain-Python source of :func:`wiql_loop`."""
    from ..learn.qlearning import kernels

    _, update = kernels(PLAIN)

    def advance(t_from, t_to, keys, state, user_type, table_of, S, nxt, cum, ctx, delay, power,
                lost, cost, top, Q, T, counts, scalars, params, valid, n_valid, work, st, rngs,
                sums, capacity, asked, buf):  # fmt: skip
        """Slots ``t_from .. t_to - 1`` (arrays updated in place; flat tables as in
        :func:`priced_loop`); ``st[S_SMOOTHED]`` follows the worth of the packets the
        capacity cuts away (the price it learns)."""
        N = state.shape[0]
        O = nxt.shape[3]  # noqa: E741
        for t in range(t_from, t_to):
            step = t + 1
            for n in range(N):
                i = table_of[ix(n)]
                row = i * S + state[ix(n)]
                rng = rngs[ix(n)]
                a = 0
                if uniform(rng) < params[ix(i), epsilon_index]:
                    a = valid[ix(row), ix(randint(rng, n_valid[ix(row)]))]
                asked[ix(n)] = a
            thr = _cut(state, user_type, table_of, S, top, Q, asked, buf, capacity)
            if thr != 0.0:
                st[S_SMOOTHED] += NU_SMOOTHING * (thr - st[S_SMOOTHED])
            for n in range(N):
                i = table_of[ix(n)]
                ty = user_type[ix(n)]
                s = state[ix(n)]
                c = asked[ix(n)]
                o = _outcome(_uniform(keys[ix(n)], t), cum[ix(ty), ix(ctx[ix(ty), ix(s)])], O)
                s2 = nxt[ix(ty), ix(s), ix(c), ix(o)]
                update(i * S + s, c, o, -cost[ix(ty), ix(s), ix(c), ix(o)], i * S + s2, step, Q,
                       T, counts, scalars[ix(i)], valid, n_valid, params[ix(i)], work,
                       rngs[ix(n)])  # fmt: skip
                sums[0, ix(n)] += delay[ix(ty), ix(s)]
                sums[1, ix(n)] += power[ix(ty), ix(s), ix(c)]
                sums[2, ix(n)] += lost[ix(ty), ix(s), ix(c), ix(o)]
                sums[3, ix(n)] += c
                state[ix(n)] = s2

    return advance


# A loop's module on disk (:func:`.kernel.cached_module`): its source and, as its globals, the
# names it reads (this module's and its factory's closure), rebuilt by :func:`loop_names`.
USERS_MODULE = """# Generated by qgreedyucb: the many-user loop {recipe!r}, cached on disk by Numba.
from qgreedyucb.learn.kernel import loop_jit
from qgreedyucb.users.learners import loop_names

globals().update(loop_names({recipe!r}))

{source}
advance = loop_jit(cache=True)(advance)
"""


def _factory(recipe: tuple[Any, ...]) -> Any:
    """The plain-Python loop of ``recipe``: ``("priced", algorithm, capped)`` or
    ``("wiql", epsilon_index)``."""
    if recipe[0] == "priced":
        from ..learn.registry import get_algorithm

        return _priced(get_algorithm(recipe[1]), recipe[2])
    return _wiql(recipe[1])


def loop_names(recipe: tuple[Any, ...]) -> dict[str, Any]:
    """The globals of ``recipe``'s loop module: this module's names and the loop's closure."""
    advance = _factory(recipe)
    cells = [c.cell_contents for c in advance.__closure__ or ()]
    return {**globals(), **dict(zip(advance.__code__.co_freevars, cells, strict=True))}


def _compiled(recipe: tuple[Any, ...], advance: Any) -> Any:
    """``advance`` compiled: from the machine's disk cache of loops where it can be (every
    worker of a command, and the next command, read the first one's machine code), else in
    memory."""
    import inspect
    import textwrap

    try:
        source = textwrap.dedent(inspect.getsource(advance))
    except OSError:  # no source to write (a frozen install): compiled in memory
        source = None
    loop = None
    if source is not None:
        loop = cached_module(USERS_MODULE.format(recipe=recipe, source=source), "users")
    return loop if loop is not None else loop_jit()(advance)
