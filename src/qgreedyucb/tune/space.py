"""The search space of a tuning study, read from the settings' own declarations.

Each numeric setting declares where a tuner looks for it beside its default and help
(``setting(..., search=(low, high, "log"))``; a string setting ``search=True``: all its
choices), so a new learner is tunable without touching the tuner. ``--space`` replaces the
declared space by the dimensions it names (``sigma=0.01:10:log,phi=0.1:10:log``, a name alone
for its declared range, ``step=harmonic|power`` for some of a string setting's choices) and
fixes a setting with one value (``theta=1``). Every range is checked against the setting's
allowed values (by building the settings at its ends) before any trial runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..errors import QGreedyUCBError
from ..learn.config import LearnerConfig
from ..learn.constrained import BudgetSettings
from ..learn.registry import get_algorithm

SCALES = ("log", "linear")


@dataclass(frozen=True)
class Dimension:
    """One setting searched: a number in ``[low, high]`` on a log or linear scale (a whole
    number for an int setting), or one of ``choices``; ``needs`` as the setting declares it
    (it is searched only while that other setting has one of those values)."""

    name: str
    low: float = math.nan
    high: float = math.nan
    scale: str = "linear"
    integer: bool = False
    choices: tuple[str, ...] = ()
    needs: tuple[str, tuple[str, ...]] | None = None

    def suggest(self, trial: Any) -> Any:
        """The trial's value of this setting (Optuna's define-by-run)."""
        if self.choices:
            return trial.suggest_categorical(self.name, list(self.choices))
        if self.integer:
            return trial.suggest_int(
                self.name, int(self.low), int(self.high), log=self.scale == "log"
            )
        return trial.suggest_float(self.name, self.low, self.high, log=self.scale == "log")

    def text(self) -> str:
        """As ``--space`` writes it: ``phi=0.1:10:log`` or ``step=harmonic|power``."""
        if self.choices:
            return f"{self.name}={'|'.join(self.choices)}"
        return f"{self.name}={self.low:g}:{self.high:g}:{self.scale}"


@dataclass(frozen=True)
class Space:
    """The dimensions searched, in order (a setting a dimension ``needs`` comes first), and
    the settings the space fixes."""

    dimensions: tuple[Dimension, ...]
    fixed: tuple[tuple[str, Any], ...] = ()

    def suggest(self, trial: Any, base: dict[str, Any]) -> dict[str, Any]:
        """The trial's settings: the space's fixed values, then each dimension whose ``needs``
        holds for the values so far (``base``: every setting's value outside the space, see
        :func:`base_settings`)."""
        values: dict[str, Any] = dict(self.fixed)
        for dim in self.dimensions:
            if dim.needs is not None:
                other, allowed = dim.needs
                if values.get(other, base.get(other)) not in allowed:
                    continue
            values[dim.name] = dim.suggest(trial)
        return values

    def texts(self) -> list[str]:
        """Every dimension and fixed value as ``--space`` writes them."""
        return [d.text() for d in self.dimensions] + [f"{k}={v}" for k, v in self.fixed]


def base_settings(algorithm: str, fixed: dict[str, Any]) -> dict[str, Any]:
    """Every setting a study may tune at its default, with those fixed on the command line."""
    budget = "power_budget" in fixed
    return {
        **{name: f.default for name, f in declared(algorithm, budget).items()},
        **fixed,
    }


def declared(algorithm: str, budget: bool) -> dict[str, Any]:
    """The fields a study of ``algorithm`` may tune, by name: its settings' and, under a
    power budget, the budget's (the multiplier rule's gains; the budget itself is not a
    setting to tune)."""
    out = {f.name: f for f in fields(get_algorithm(algorithm).settings)}
    if budget:
        out.update({f.name: f for f in fields(BudgetSettings) if f.name != "power_budget"})
    return out


def _dimension(f: Any, low: float, high: float, scale: str) -> Dimension:
    return Dimension(
        f.name, low, high, scale, integer=str(f.type) == "int", needs=f.metadata.get("needs")
    )


def _declared_dimension(f: Any) -> Dimension | None:
    search = f.metadata.get("search")
    if search is None or search is False:
        return None
    if search is True:
        return Dimension(f.name, choices=tuple(f.metadata["choices"]), needs=f.metadata["needs"])
    return _dimension(f, *search)


def _ordered(dims: list[Dimension]) -> tuple[Dimension, ...]:
    """The dimensions with each one a dimension ``needs`` before it."""
    names = [d.name for d in dims]
    first = [d for d in dims if any(o.needs and o.needs[0] == d.name for o in dims)]
    return tuple(first + [d for d in dims if d not in first and d.name in names])


def default_space(algorithm: str, fixed: dict[str, Any]) -> Space:
    """Every setting of ``algorithm`` (and of its budget, under one) that declares where to
    search, but those fixed on the command line."""
    budget = "power_budget" in fixed
    dims = [
        d
        for f in declared(algorithm, budget).values()
        if f.name not in fixed and (d := _declared_dimension(f)) is not None
    ]
    if not dims:
        raise QGreedyUCBError(
            f"--algo {algorithm}: declares no setting to tune; give the dimensions with "
            "--space NAME=LOW:HIGH[:log|linear]"
        )
    return Space(_ordered(dims))


def parse_space(text: str | None, algorithm: str, fixed: dict[str, Any]) -> Space:
    """``--space`` parsed and checked against the settings (None: :func:`default_space`)."""
    if text is None:
        return default_space(algorithm, fixed)
    known = declared(algorithm, "power_budget" in fixed)
    dims: list[Dimension] = []
    pinned: list[tuple[str, Any]] = []
    for item in (p.strip() for p in text.split(",")):
        name, _, spec = item.partition("=")
        name = name.strip()
        if name not in known:
            raise QGreedyUCBError(
                f"--space: {name!r} is not a setting of {algorithm}"
                + (" or of its power budget" if "power_budget" in fixed else "")
                + f"; allowed: {', '.join(known)}"
            )
        if name in fixed or name in [d.name for d in dims] + [k for k, _ in pinned]:
            raise QGreedyUCBError(f"--space: {name} is given twice (or also as --{name})")
        entry = _entry(known[name], spec.strip(), item)
        if isinstance(entry, Dimension):
            dims.append(entry)
        else:
            pinned.append((name, entry))
    space = Space(_ordered(dims), tuple(pinned))
    check_space(space, algorithm, fixed)
    return space


def _entry(f: Any, spec: str, item: str) -> Dimension | Any:
    """One ``--space`` item: a dimension, or a fixed value."""
    choices = f.metadata.get("choices")
    if not spec:
        dim = _declared_dimension(f)
        if dim is None:
            raise QGreedyUCBError(
                f"--space: {f.name} declares no range to search; give {f.name}=LOW:HIGH[:log]"
            )
        return dim
    if choices is not None:
        picked = tuple(c.strip() for c in spec.split("|"))
        for c in picked:
            if c not in choices:
                raise QGreedyUCBError(
                    f"--space: {item!r}: {c!r} is not a value of {f.name}; allowed: "
                    + "|".join(choices)
                )
        if len(picked) == 1:
            return picked[0]
        return Dimension(f.name, choices=picked, needs=f.metadata.get("needs"))
    parts = spec.split(":")
    scale = "linear"
    if len(parts) == 3:
        scale = parts.pop().strip()
        if scale not in SCALES:
            raise QGreedyUCBError(f"--space: {item!r}: scale {scale!r}; allowed: log, linear")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise QGreedyUCBError(
            f"--space: {item!r}: give {f.name}=LOW:HIGH[:log|linear] or {f.name}=VALUE"
        ) from None
    if len(numbers) == 1:
        return int(numbers[0]) if str(f.type) == "int" else numbers[0]
    if len(numbers) != 2 or not numbers[0] < numbers[1]:
        raise QGreedyUCBError(f"--space: {item!r}: needs LOW < HIGH")
    if scale == "log" and numbers[0] <= 0:
        raise QGreedyUCBError(f"--space: {item!r}: a log scale needs LOW > 0")
    return _dimension(f, numbers[0], numbers[1], scale)


def check_space(space: Space, algorithm: str, fixed: dict[str, Any]) -> None:
    """Refuse a range end or fixed value the setting does not allow: the settings are built
    at each (with the setting another one ``needs`` set as it needs), and their own check's
    message is the refusal's."""
    searched = {d.name for d in space.dimensions}
    base = {**base_settings(algorithm, fixed), **dict(space.fixed)}
    for dim in space.dimensions:
        if dim.needs is not None and dim.needs[0] not in searched:
            other, allowed = dim.needs
            if base.get(other) not in allowed:
                raise QGreedyUCBError(
                    f"--space: {dim.name} has an effect only with "
                    + " or ".join(f"{other}={v!r}" for v in allowed)
                    + f", and {other} is {base.get(other)!r}; drop {dim.name}, or set or "
                    f"search {other}"
                )
    probes: list[tuple[str, dict[str, Any]]] = [
        (f"{name}={value}", {name: value}) for name, value in space.fixed
    ]
    for dim in space.dimensions:
        ends: list[Any] = list(dim.choices) if dim.choices else [dim.low, dim.high]
        if dim.integer:
            ends = [int(v) for v in ends]
        probes += [(dim.text(), {dim.name: v}) for v in ends]
    for label, probe in probes:
        name = next(iter(probe))
        need = declared(algorithm, "power_budget" in fixed)[name].metadata.get("needs")
        values: dict[str, Any] = {**fixed, **dict(space.fixed), **probe}
        if need is not None and values.get(need[0]) not in need[1]:
            values[need[0]] = need[1][0]  # the setting it needs, as it needs it
        try:
            LearnerConfig.from_flat(algorithm, values)
        except QGreedyUCBError as exc:
            raise QGreedyUCBError(f"--space: {label}: {exc}") from None
