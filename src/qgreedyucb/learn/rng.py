"""A small inlined random generator for the compiled loops: xoshiro256** (Blackman, Vigna).

The state is a (4,) uint64 array, so a run's random state is saved and restored like any other
array; streams are seeded from :class:`numpy.random.SeedSequence`. Calling the generator from
a compiled loop costs a few nanoseconds, about half of Numba's ``np.random``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53


def seed_streams(seed: int, n: int = 2) -> list[np.ndarray]:
    """Independent xoshiro256** states spawned from ``seed``: n arrays of shape (4,) uint64.

    Stream 0 is the environment's (arrivals), stream 1 the agent's (exploration, ties).
    """
    children = np.random.SeedSequence(int(seed)).spawn(n)
    return [c.generate_state(4, np.uint64) for c in children]


@njit
def _rotl(x: np.uint64, k: int) -> np.uint64:
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit
def next_u64(state: np.ndarray) -> np.uint64:
    """Advance the generator and return 64 random bits."""
    s0, s1, s2, s3 = state[0], state[1], state[2], state[3]
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    state[0], state[1], state[2], state[3] = s0, s1, s2, s3
    return result


@njit
def uniform(state: np.ndarray) -> float:
    """A uniform double in [0, 1) from the top 53 bits."""
    return float(next_u64(state) >> np.uint64(11)) * _TO_UNIT


@njit
def randint(state: np.ndarray, n: int) -> int:
    """A uniform integer in 0..n-1 (n is small here: the bias is below 2**-50)."""
    return int(uniform(state) * n)


@njit
def normal(state: np.ndarray) -> float:
    """A standard normal draw (Box-Muller, one of the pair; two uniforms)."""
    u = 1.0 - uniform(state)  # in (0, 1]
    v = uniform(state)
    return float(np.sqrt(-2.0 * np.log(u)) * np.cos(2.0 * np.pi * v))


@njit
def gamma(state: np.ndarray, shape: float) -> float:
    """A Gamma(shape, 1) draw, shape > 0 (Marsaglia, Tsang 2000; shape < 1 by boosting)."""
    boost = 1.0
    if shape < 1.0:
        boost = (1.0 - uniform(state)) ** (1.0 / shape)
        shape += 1.0
    d = shape - 1.0 / 3.0
    c = 1.0 / np.sqrt(9.0 * d)
    out = 0.0
    while True:
        x = normal(state)
        v = 1.0 + c * x
        if v <= 0.0:
            continue
        v = v * v * v
        u = 1.0 - uniform(state)
        if np.log(u) < 0.5 * x * x + d - d * v + d * np.log(v):
            out = d * v
            break
    return out * boost
