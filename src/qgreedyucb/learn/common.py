"""Pieces every learner shares: greedy choices over valid actions and the step size.

``valid`` is the (S, A) array of each state's valid actions (padded), ``n_valid`` (S,) their
count; a learner only ever looks at ``valid[s, :n_valid[s]]``. The helpers index the 2-D
tables directly instead of taking row views: in the compiled loop that is several times
faster.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from .rng import randint, uniform

TIES = ("random", "lowest")


@njit(inline="always")
def max_valid(table: np.ndarray, s: int, valid: np.ndarray, n_valid: np.ndarray) -> float:
    """``max_a table[s, a]`` over the valid actions of ``s``."""
    best = table[s, valid[s, 0]]
    for j in range(1, n_valid[s]):
        v = table[s, valid[s, j]]
        if v > best:
            best = v
    return best


@njit(inline="always")
def argmax_valid(table: np.ndarray, s: int, valid: np.ndarray, n_valid: np.ndarray,
                 random_ties: bool, rng: np.ndarray) -> int:
    """Greedy valid action of ``s``; ties broken uniformly at random (one draw) or lowest."""
    # One exit point: inlined early returns compile to much slower code here.
    n = n_valid[s]
    best = table[s, valid[s, 0]]
    arg = valid[s, 0]
    count = 1
    for j in range(1, n):
        v = table[s, valid[s, j]]
        if v > best:
            best = v
            arg = valid[s, j]
            count = 1
        elif v == best:
            count += 1
    if count > 1 and random_ties:
        pick = randint(rng, count)
        for j in range(n):
            if table[s, valid[s, j]] == best:
                if pick == 0:
                    arg = valid[s, j]
                    break
                pick -= 1
    return arg


@njit(inline="always")
def epsilon_greedy(table: np.ndarray, s: int, valid: np.ndarray, n_valid: np.ndarray,
                   epsilon: float, random_ties: bool, rng: np.ndarray) -> int:
    """With probability epsilon a uniform valid action, else the greedy one (one draw)."""
    if uniform(rng) < epsilon:
        a = valid[s, randint(rng, n_valid[s])]
    else:
        a = argmax_valid(table, s, valid, n_valid, random_ties, rng)
    return a


@njit(inline="always")
def epsilon_greedy_act(s, t, q, table, counts, scalars, valid, n_valid, params, rng):
    """The ``act`` of every epsilon-greedy learner: ``params[0]`` is epsilon and the last
    entry the tie rule (0 = random)."""
    return epsilon_greedy(q, s, valid, n_valid, params[0], params[params.shape[0] - 1] == 0.0,
                          rng)


@njit(inline="always")
def step_size(k: int, phi: float, theta: float) -> float:
    """Visit-count step size ``gamma_k = phi / (k + theta)`` (paper Section 3.2)."""
    return phi / (k + theta)


@dataclass(frozen=True)
class Settings:
    """Base of every learner's settings: validated, frozen, packed into a float array.

    Subclasses list their fields in the order of their ``params`` indices.
    """

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:  # overridden
        pass

    def to_params(self) -> np.ndarray:
        """The settings as a float64 array for the compiled kernel (strings as indices)."""
        out = []
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "ties":
                v = TIES.index(v)
            elif isinstance(v, str):
                v = _CHOICES[f.name].index(v)
            out.append(float(v))
        return np.array(out, dtype=np.float64)

    def as_dict(self) -> dict[str, object]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_CHOICES: dict[str, tuple[str, ...]] = {"target": ("q", "qhat")}


def check_exploration(settings: Settings) -> None:
    """The checks every learner shares: epsilon in [0, 1], phi, theta > 0, a known tie rule."""
    check_unit("epsilon", settings.epsilon)  # type: ignore[attr-defined]
    check_positive("phi", settings.phi)  # type: ignore[attr-defined]
    check_positive("theta", settings.theta)  # type: ignore[attr-defined]
    check_choice("ties", settings.ties, TIES)  # type: ignore[attr-defined]


def check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and not isinstance(value, bool)) or not value > 0 \
            or value != value or value == float("inf"):
        raise ValueError(f"{name}={value!r}: must be a finite number > 0")


def check_unit(name: str, value: float, *, open_low: bool = False, open_high: bool = False
               ) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and value == value
    if ok:
        ok = (value > 0 if open_low else value >= 0) and (value < 1 if open_high else value <= 1)
    if not ok:
        lo, hi = ("(" if open_low else "["), (")" if open_high else "]")
        raise ValueError(f"{name}={value!r}: must lie in {lo}0, 1{hi}")


def check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: allowed: {', '.join(repr(a) for a in allowed)}")


def check_state(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name}={value!r}: must be a state index >= 0")
