"""The toolkit's process-wide state, listed in one place, and one way to clear its caches.

Caches (cleared by :func:`clear`; each only saves time, never changes a number):

- every function decorated with :func:`process_cache`: the compiled kernels of each learner
  and form (``learn/<algorithm>.kernels``, ``learn/constrained.model_free_form``,
  ``learn/adapt.adaptive_kernels``, ``learn/common.epsilon_greedy_act`` and
  ``follow_work_policy``, ``learn/certainty.constrained``), the compiled loops
  (``learn/kernel.loop_jit``, ``make_advance``, ``_cached_loop``);
- ``learn.runner.POLICY_SCORES``: the exact (gain, cost, power) of recorded policies, by MDP
  digest and policy, at most 64 MB;
- ``learn.constrained._TARGETS``: the exact answer of P1 (the LP) by MDP digest and power
  budget (the latest 64), which the runs of one system and budget share;
- ``users.learning._EXACT``: a many-user system's reference rule and exact answers by
  system and budget (the latest 16), which its seeds and learners share;
- ``users.scoring._SCORES``: a joint rule's simulated score by system, rule digest, slots
  and seed (the latest 256), and ``users.scoring._PLANTS``: the simulator's arrays of the
  latest 4 systems scored;
- ``solve.lp._FLOORS``: an MDP's least achievable power (an LP) by MDP digest (the latest
  64), which a plan's budget check and P1's own share;
- ``users.exact._CORNERS``: each user system's trade-off corners, exactly evaluated, by MDP
  digest and weight (the latest 256);
- ``learn.kernel``'s note that the disk cache of loops failed (a warning is given once a
  process).

State that is not a cache (not cleared; each is what a process is doing):

- ``parallel._REPORT``: where this process reports progress (set for the length of a
  ``map_unordered`` call, or by a pool worker's initialiser);
- ``experiments.store._HELD``: the results-folder locks this process holds, for re-entry;
- ``experiments.backends._STARTED``: the Ray session this module started, reused by the
  experiments of one command.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

_CLEARERS: dict[str, Callable[[], None]] = {}


def process_cache(func: F) -> F:
    """:func:`functools.cache`, listed among the caches :func:`clear` empties."""
    cached = functools.cache(func)
    _CLEARERS[f"{func.__module__}.{func.__qualname__}"] = cached.cache_clear
    return cached  # type: ignore[return-value]


def register(name: str, clearer: Callable[[], None]) -> None:
    """List another process-wide cache under ``name``, with the function that empties it."""
    _CLEARERS[name] = clearer


class Latest(dict[Any, Any]):
    """A cache of the ``size`` answers used last, by key (the least recently used go
    first); with a ``name``, a process-wide one, listed among the caches :func:`clear`
    empties."""

    def __init__(self, name: str | None, size: int) -> None:
        super().__init__()
        self.size = size
        if name is not None:
            register(name, self.clear)

    def get(self, key: Any, default: Any = None) -> Any:
        """The answer under ``key`` (now the most recently used), or ``default``."""
        if key not in self:
            return default
        value = self[key] = self.pop(key)
        return value

    def keep(self, key: Any, value: Any) -> Any:
        """Remember ``value`` under ``key``; returns it."""
        self[key] = value
        while len(self) > self.size:
            self.pop(next(iter(self)))
        return value


def caches() -> list[str]:
    """The names of the process-wide caches, as :func:`clear` empties them."""
    return sorted(_CLEARERS)


def clear() -> None:
    """Empty every process-wide cache (compiled kernels are rebuilt, or loaded from the disk
    cache of loops, when next asked for)."""
    for clearer in _CLEARERS.values():
        clearer()
