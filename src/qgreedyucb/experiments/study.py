"""What a study command (``frontier``, ``budget``, ``traffic``) wrote."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .aggregate import bootstrap_ci


def interval_of(values: Any, confidence: float = 0.95) -> dict[str, float]:
    """A table cell: the mean of ``values`` and its bootstrap interval (:func:`bootstrap_ci`),
    as ``{"mean", "low", "high"}``."""
    mean, low, high = bootstrap_ci(values, confidence)
    return {"mean": mean, "low": low, "high": high}


def interval_text(cell: dict[str, float], digits: str = "{:.3g}") -> str:
    """A cell of :func:`interval_of` as ``mean [low, high]`` (the mean alone when the
    interval is empty; ``n/a`` when there is no mean)."""
    if not math.isfinite(cell["mean"]):
        return "n/a"
    if cell["low"] == cell["high"]:
        return digits.format(cell["mean"])
    return (f"{digits.format(cell['mean'])} [{digits.format(cell['low'])}, "
            f"{digits.format(cell['high'])}]")


@dataclass
class Study:
    """A study's folder, its table rows, its figures, its wall time, the name of its table
    file and, for a study that reads its table against a claim, its verdict."""

    out: Path
    rows: list[dict[str, Any]]
    figures: list[Path]
    seconds: float
    table: str
    verdict: str | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"out": str(self.out), "rows": self.rows,
                               "seconds": self.seconds,
                               "figures": [str(p) for p in self.figures],
                               "table": str(self.out / self.table)}
        if self.verdict is not None:
            out["verdict"] = self.verdict
        return out
