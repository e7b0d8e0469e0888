"""What a study command (``frontier``, ``budget``, ``traffic``) wrote."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .aggregate import bootstrap_ci
from .run import run_experiment
from .store import claim_output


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
    return (
        f"{digits.format(cell['mean'])} [{digits.format(cell['low'])}, "
        f"{digits.format(cell['high'])}]"
    )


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
        out: dict[str, Any] = {
            "out": str(self.out),
            "rows": self.rows,
            "seconds": self.seconds,
            "figures": [str(p) for p in self.figures],
            "table": str(self.out / self.table),
        }
        if self.verdict is not None:
            out["verdict"] = self.verdict
        return out


def run_study(
    kind: str,
    out: str | Path,
    experiments: list[Any],
    write: Callable[[Path], tuple[list[dict[str, Any]], list[Path]]],
    table: str,
    *,
    verdict: Callable[[list[dict[str, Any]]], str] | None = None,
    force: bool = False,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> Study:
    """Run a study: its experiments into ``out/results`` (a folder the toolkit owns, see
    :func:`.store.claim_output`; finished runs are kept), then ``write(out)`` its table and
    figures, which returns the table's rows and the files written; ``verdict`` reads the
    rows against the study's claim."""
    start = time.perf_counter()
    root = Path(out)
    with claim_output(root, force=force, kind=kind):
        for exp in experiments:
            run_experiment(
                exp, root / "results", backend=backend, workers=workers, progress=progress
            )
        rows, written = write(root)
    return Study(
        root,
        rows,
        written,
        time.perf_counter() - start,
        table,
        None if verdict is None else verdict(rows),
    )
