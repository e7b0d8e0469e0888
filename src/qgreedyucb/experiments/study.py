"""What a study command (``frontier``, ``budget``, ``traffic``) wrote."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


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
