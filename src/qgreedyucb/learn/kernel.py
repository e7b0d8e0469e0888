"""The one compiled simulation loop every learner shares.

:func:`make_advance` builds the loop around an algorithm's own ``act`` and ``update``;
Numba compiles one specialised loop per algorithm, so there is no per-step dispatch and the
loop itself is written once. The
environment half samples the successor from the MDP's rows with its own random stream (one
uniform per step, whatever the agent does: the same seed gives every algorithm the same
arrivals); the agent half only sees ``(s, a, r, s')``.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np
from numba import njit

from ..errors import QGreedyUCBWarning
from .rng import uniform


@functools.cache
def loop_jit() -> Any:
    """``njit(_nrt=False)`` where this Numba accepts it, else plain ``njit`` (one warning).

    ``_nrt`` is a private Numba option (checked on the releases pinned in pyproject.toml);
    the loop allocates nothing, so without reference counting it is 2-3x faster. A Numba
    that refuses the option only costs speed, never correctness.
    """
    try:
        probe = njit(_nrt=False)(lambda x: x + 1)  # type: ignore[call-overload]
        probe(1)
    except Exception as exc:  # Numba reports an unknown option at compile time
        warnings.warn(f"this Numba refuses _nrt=False ({type(exc).__name__}: {exc}); the "
                      "learner loop runs with reference counting, 2-3x slower",
                      QGreedyUCBWarning, stacklevel=3)
        return njit
    return functools.partial(njit, _nrt=False)


@functools.cache
def make_advance(act: Any, update: Any) -> Any:
    """The compiled loop specialised to one algorithm's ``act`` and ``update`` (cached).

    ``act(s, t, Q, table, counts, scalars, valid, n_valid, params, rng) -> a`` and
    ``update(s, a, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params, rng)``
    are captured by the loop rather than passed in, so Numba inlines them into it; and the
    loop runs without reference counting (it allocates nothing), so the arrays handed to the
    inlined helpers cost no atomic operations. Each choice is worth 2-3x (measured).
    """

    @loop_jit()
    def advance(steps, t, s, next_state, next_prob, next_reward, valid, n_valid,
                Q, table, counts, scalars, params, agent_rng, env_rng):
        """Run ``steps`` slots from global step ``t`` in state ``s``.

        Arrays are updated in place. Returns the new ``(t, s, sum of rewards)``.
        """
        total = 0.0
        last = next_state.shape[2] - 1
        for _ in range(steps):
            t += 1
            a = act(s, t, Q, table, counts, scalars, valid, n_valid, params, agent_rng)
            u = uniform(env_rng)
            k = 0
            acc = next_prob[s, a, 0]
            while u >= acc and k < last and next_prob[s, a, k + 1] > 0.0:
                k += 1
                acc += next_prob[s, a, k]
            s_next = next_state[s, a, k]
            r = next_reward[s, a, k]
            update(s, a, r, s_next, t, Q, table, counts, scalars, valid, n_valid, params,
                   agent_rng)
            total += r
            s = s_next
        return t, s, total

    return advance


def valid_lists(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, A) padded valid actions per state, ascending, and (S,) their counts."""
    S, A = valid.shape
    n_valid = valid.sum(axis=1).astype(np.int64)
    lists = np.zeros((S, A), dtype=np.int64)
    for s in range(S):
        acts = np.flatnonzero(valid[s])
        lists[s, : len(acts)] = acts
    return lists, n_valid
