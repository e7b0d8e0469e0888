"""The exogenous parts of the general system: batch-size laws, Markov chains, channel gains.

Each is given as text (the command line: ``"0:0.6,5:0.4"``, rows separated by ``;``) or as
Python / TOML values (lists of numbers or of rows), checked here, and returned as plain
tuples. Every error is one line naming the parameter and the value.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import QGreedyUCBError

TOLERANCE = 1e-9  # a pmf or a transition row must sum to 1 within this


def _fail(name: str, value: Any, text: str) -> QGreedyUCBError:
    return QGreedyUCBError(f"{name}={value!r}: {text}")


def _real(name: str, value: Any, item: Any) -> float:
    if isinstance(item, bool) or not isinstance(item, int | float | np.integer | np.floating):
        if isinstance(item, str):
            try:
                item = float(item)
            except ValueError:
                raise _fail(name, value, f"{item!r} is not a number") from None
        else:
            raise _fail(name, value, f"{item!r} is not a number")
    out = float(item)
    if not math.isfinite(out):
        raise _fail(name, value, f"{item!r} is not finite")
    return out


def _rows(name: str, value: Any) -> list[Any]:
    """Text ``"a,b;c,d"`` or a list of rows (or one row) as a list of rows."""
    if isinstance(value, str):
        rows = [r.strip() for r in value.split(";")]
        if not all(rows):
            raise _fail(name, value, "an empty row; rows are separated by ';'")
        return [r.split(",") for r in rows]
    if isinstance(value, list | tuple | np.ndarray):
        value = list(value)
        if value and all(isinstance(r, list | tuple | np.ndarray) for r in value):
            return [list(r) for r in value]
        return [value]
    raise _fail(name, value, "must be text such as '0.9,0.1;0.3,0.7' or a list of rows")


def parse_pmfs(name: str, value: Any) -> tuple[tuple[int, ...], tuple[tuple[float, ...], ...]]:
    """One batch-size pmf per arrival state: sizes and probabilities.

    Accepts ``"0:0.6,5:0.4"`` (``;`` between arrival states), ``{0: 0.6, 5: 0.4}``, a list
    of ``[size, probability]`` pairs, or a list of such lists (or dicts), one per arrival
    state.

    Returns:
        ``sizes`` (ascending, the union over the states) and one row of probabilities per
        arrival state, aligned with ``sizes``.

    Raises:
        QGreedyUCBError: a size that is negative or not an integer, a size given twice, a
            probability outside [0, 1], or a pmf that does not sum to 1 within 1e-9.

    Example:
        >>> parse_pmfs("arrivals", "0:0.6,5:0.4")
        ((0, 5), ((0.6, 0.4),))
    """
    laws = [_law(name, value, pairs) for pairs in _pmf_pairs(name, value)]
    sizes = tuple(sorted(set().union(*laws)))
    return sizes, tuple(tuple(law.get(b, 0.0) for b in sizes) for law in laws)


def _pmf_pairs(name: str, value: Any) -> list[list[tuple[Any, Any]]]:
    """The (size, probability) pairs of each arrival state, as given (checked later)."""
    states: list[list[tuple[Any, Any]]] = []
    if isinstance(value, str):
        for row in _rows(name, value):
            pairs = []
            for item in row:
                size, sep, prob = item.partition(":")
                if not sep:
                    raise _fail(
                        name, value, f"{item.strip()!r} is not size:probability (e.g. 0:0.6,5:0.4)"
                    )
                pairs.append((size.strip(), prob.strip()))
            states.append(pairs)
    elif isinstance(value, dict):
        states.append(list(value.items()))
    elif isinstance(value, list | tuple) and value:
        many = all(isinstance(v, dict) for v in value) or all(
            isinstance(v, list | tuple) and v and all(isinstance(p, list | tuple) for p in v)
            for v in value
        )
        for state in value if many else [value]:
            items = list(state.items()) if isinstance(state, dict) else list(state)
            if not all(isinstance(p, list | tuple) and len(p) == 2 for p in items):
                raise _fail(name, value, "must list [size, probability] pairs")
            states.append([tuple(p) for p in items])
    else:
        raise _fail(
            name,
            value,
            "must be text such as '0:0.6,5:0.4', a table {size: "
            "probability}, or a list of [size, probability] pairs",
        )
    return states


def _law(name: str, value: Any, pairs: list[tuple[Any, Any]]) -> dict[int, float]:
    """One arrival state's pmf, checked: sizes whole and distinct, probabilities in [0, 1]
    summing to 1 within :data:`TOLERANCE`."""
    law: dict[int, float] = {}
    for size_item, prob_item in pairs:
        size = _real(name, value, size_item)
        if not size.is_integer() or size < 0:
            raise _fail(name, value, f"batch size {size_item!r}: must be an integer >= 0")
        prob = _real(name, value, prob_item)
        if not 0.0 <= prob <= 1.0:
            raise _fail(name, value, f"probability {prob_item!r}: must lie in [0, 1]")
        if int(size) in law:
            raise _fail(name, value, f"batch size {int(size)} is given twice")
        law[int(size)] = prob
    total = math.fsum(law.values())
    if abs(total - 1.0) > TOLERANCE:
        raise _fail(
            name,
            value,
            f"probabilities sum to {total:.12g}; allowed: a pmf that sums to 1 (within 1e-9)",
        )
    return law


def parse_matrix(name: str, value: Any, n: int | None = None) -> tuple[tuple[float, ...], ...]:
    """A stochastic matrix: text ``"0.9,0.1;0.3,0.7"`` or a list of rows.

    Args:
        n: the number of states it must have (None: any).

    Raises:
        QGreedyUCBError: not square, the wrong size, an entry outside [0, 1], or a row that
            does not sum to 1 within 1e-9.
    """
    rows = [[_real(name, value, x) for x in row] for row in _rows(name, value)]
    size = len(rows)
    if any(len(r) != size for r in rows):
        raise _fail(
            name,
            value,
            f"must be square: {size} rows of {size} numbers, got rows "
            f"of {sorted({len(r) for r in rows})}",
        )
    if n is not None and size != n:
        raise _fail(
            name, value, f"must be {n} x {n}, one row and column per state, got {size} x {size}"
        )
    for i, row in enumerate(rows):
        if min(row) < 0 or max(row) > 1:
            raise _fail(name, value, f"row {i}: entries must lie in [0, 1]")
        total = math.fsum(row)
        if abs(total - 1.0) > TOLERANCE:
            raise _fail(
                name,
                value,
                f"row {i} sums to {total:.12g}; allowed: rows that sum to 1 (within 1e-9)",
            )
    return tuple(tuple(r) for r in rows)


def parse_gains(name: str, value: Any) -> tuple[float, ...]:
    """Channel gains ``g_h > 0``: text ``"1.0,0.5"`` or a list of numbers."""
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, list | tuple | np.ndarray) or len(items) == 0:
        raise _fail(name, value, "must be one gain per channel state, e.g. 1.0,0.5")
    gains = tuple(_real(name, value, x) for x in items)
    if min(gains) <= 0:
        raise _fail(name, value, "gains must be > 0")
    return gains


def stationary(matrix: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """The stationary distribution of a chain with one closed class ((1,) for one state)."""
    P = np.asarray(matrix, dtype=float)
    n = P.shape[0]
    if n == 1:
        return np.ones(1)
    A = np.vstack([P.T - np.eye(n), np.ones((1, n))])
    b = np.zeros(n + 1)
    b[-1] = 1.0
    pi = np.linalg.lstsq(A, b, rcond=None)[0]
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()
