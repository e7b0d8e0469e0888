"""What every study is: the :class:`Study` protocol, what a study wrote (:class:`StudyResult`)
and the table cells the studies share.

A study turns a mode (``quick`` or ``full``) and its choices into experiments, runs them into a
folder the toolkit owns (resumable: finished runs are kept), and writes a table (Markdown, CSV,
JSON), figures and, for a study that reads its table against a claim, a verdict. A new study is
one module in ``studies/`` with a :class:`Study` subclass, one line in ``studies.STUDIES`` and
one command in ``cli/studies.py`` (see docs/architecture.md).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from ..errors import QGreedyUCBError
from ..experiments.aggregate import bootstrap_ci
from ..experiments.execute import progress_line, run_experiment
from ..experiments.store import claim_output
from ..io import output_folder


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
class StudyResult:
    """A study's folder, its table rows, its figures, its wall time, the name of its table
    file and, for a study that reads its table against a claim, its verdict."""

    out: Path
    rows: list[dict[str, Any]]
    figures: list[Path]
    seconds: float
    table: str
    verdict: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """What a study command prints under ``--json``."""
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
) -> StudyResult:
    """Run a study: its experiments into ``out/results`` (a folder the toolkit owns, see
    :func:`.store.claim_output`; finished runs are kept), then ``write(out)`` its table and
    figures, which returns the table's rows and the files written; ``verdict`` reads the
    rows against the study's claim."""
    start = time.perf_counter()
    root = output_folder(out)
    with claim_output(root, force=force, kind=kind):
        n = len(experiments) + 1
        for i, exp in enumerate(experiments, 1):
            run_experiment(
                exp,
                root / "results",
                backend=backend,
                workers=workers,
                progress=progress,
                section=f"[{i}/{n}]",
            )
        if progress:
            progress_line(f"[{n}/{n}] the table and the figures")
        rows, written = write(root)
    return StudyResult(
        root,
        rows,
        written,
        time.perf_counter() - start,
        table,
        None if verdict is None else verdict(rows),
    )


class Study(ABC):
    """A study, declared once: its name (the command, the default folder and the manifest's
    kind), its modes, the experiments a mode and its choices expand to, and what is written
    from their results.

    Subclasses define :attr:`name`, :attr:`modes`, :meth:`plan`, :meth:`write` and
    :meth:`to_markdown`, and :meth:`verdict` if the study reads its table against a claim;
    :meth:`run` is the same for every study."""

    name: ClassVar[str]
    modes: ClassVar[dict[str, dict[str, Any]]]

    @property
    def table(self) -> str:
        """The Markdown table's file name in the study's folder."""
        return f"{self.name}.md"

    choices: ClassVar[tuple[str, ...]] = ()  # the names plan() takes besides the sizes

    def chosen(self, choices: dict[str, Any]) -> dict[str, Any]:
        """The study's choices (each None when not given); an unknown one is refused."""
        for key in choices:
            if key not in self.choices:
                raise QGreedyUCBError(
                    f"{key}: not a choice of the {self.name} study; allowed: "
                    + ", ".join(self.choices)
                )
        return {key: choices.get(key) for key in self.choices}

    def mode(self, mode: str) -> dict[str, Any]:
        """A mode's sizes, or an error naming the allowed modes."""
        if mode not in self.modes:
            raise QGreedyUCBError(f"mode={mode!r}: allowed: {', '.join(self.modes)}")
        return self.modes[mode]

    @abstractmethod
    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        """The experiments of ``mode`` (``steps`` and ``seeds`` override the mode's; the
        choices narrow the learners, systems, rules or variants, by study)."""

    @abstractmethod
    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        """The table (``.md``, ``.csv``, ``.json`` in ``out``) and figures of the runs of
        ``experiments`` found in ``results``: the table's rows and the files written."""

    @abstractmethod
    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        """The table's rows as Markdown."""

    def verdict(self, rows: list[dict[str, Any]]) -> str | None:
        """The rows read against the study's claim (None: the study makes no claim)."""
        return None

    def _verdict_text(self, rows: list[dict[str, Any]]) -> str:
        return self.verdict(rows) or ""

    def run(
        self,
        out: str | Path | None = None,
        *,
        mode: str = "quick",
        steps: int | None = None,
        seeds: int | None = None,
        backend: str = "local",
        workers: int | None = None,
        progress: bool = True,
        force: bool = False,
        **choices: Any,
    ) -> StudyResult:
        """Run the study into ``out`` (default: a folder named after it; resumable) and write
        its table and figures."""
        self.mode(mode)
        experiments = self.plan(mode, steps=steps, seeds=seeds, **choices)
        return run_study(
            self.name,
            self.name if out is None else out,
            experiments,
            lambda root: self.write(root, root / "results", experiments),
            self.table,
            verdict=None if type(self).verdict is Study.verdict else self._verdict_text,
            force=force,
            backend=backend,
            workers=workers,
            progress=progress,
        )


def size_of(experiments: list[Any]) -> tuple[int, int]:
    """The steps and the number of seeds of a study's experiments (every run has the same)."""
    runs = [r for e in experiments for r in e.runs]
    return runs[0].steps, len({r.seed for r in runs})
