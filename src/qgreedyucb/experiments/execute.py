"""Run an experiment into a results store: skip what is done, redo what is corrupt."""

from __future__ import annotations

import json
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import QGreedyUCBWarning
from ..io import atomic_path, write_json_atomic
from ..learn.constrained import budget_target
from ..solve import policy_iteration
from .backends import Optimal, make_backend
from .spec import Experiment, RunSpec
from .store import Problem, ResultStore, claim_output


@dataclass
class ExperimentReport:
    """What :func:`run_experiment` did."""

    out: Path
    computed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    corrupt: list[Problem] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """What the command prints under ``--json``: the folder, the counts, the corrupt runs."""
        return {
            "out": str(self.out),
            "computed": len(self.computed),
            "skipped": len(self.skipped),
            "corrupt": [{"id": p.run_id, "reason": p.reason} for p in self.corrupt],
        }


def write_tables(out: str | Path, runs: Any, checkpoints: Any) -> tuple[Any, Any]:
    """Write the statistics (``statistics.csv``; with the paired comparisons,
    ``statistics.json``) and ``paired_regret.csv`` into ``out`` (atomically) and return the two
    tables. (A run's own ``runs/<id>/summary.json`` holds its final numbers, another schema.)"""
    from .aggregate import paired_regret, summarize

    summary = summarize(runs, checkpoints)
    paired = paired_regret(runs, checkpoints)
    root = Path(out)
    for name, frame in (("statistics", summary), ("paired_regret", paired)):
        with atomic_path(root / f"{name}.csv") as tmp:
            frame.to_csv(tmp, index=False)
    write_json_atomic(
        root / "statistics.json",
        {"statistics": summary.to_dict("records"), "paired_regret": paired.to_dict("records")},
    )
    return summary, paired


def optimal_for(specs: list[RunSpec]) -> dict[str, Optimal]:
    """The exact optimum (gain, policy) of every distinct system and budget, by
    :func:`optimal_key`."""
    out: dict[str, Optimal] = {}
    for spec in specs:
        key = optimal_key(spec)
        if key not in out:
            mdp = spec.queue().mdp()
            budget = spec.learner()[1]
            if budget is not None:  # scored on the Lagrangian system at lambda*
                mdp = budget_target(mdp, budget.power_budget).lagrangian
            sol = policy_iteration(mdp)
            out[key] = (sol.gain, sol.greedy.tolist())
    return out


def optimal_key(spec: RunSpec) -> str:
    """Runs with the same key share their exact optimum: the system and the budget."""
    return json.dumps([spec.system, spec.settings.get("power_budget")], sort_keys=True)


def progress_line(text: str) -> None:
    """One line of progress on stderr, beside any progress bar (tqdm's own writer)."""
    from tqdm import tqdm

    tqdm.write(text, file=sys.stderr)


def run_experiment(
    experiment: Experiment,
    out: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    force: bool = False,
    progress: bool = True,
    temp_dir: str | None = None,
    section: str | None = None,
) -> ExperimentReport:
    """Run every run of ``experiment`` not already complete in ``out``.

    With ``progress``, one line on stderr: a bar over the steps to compute, with the runs done
    of how many and tqdm's estimate of the time left, headed by ``section`` (``"[2/7]"`` in a
    reproduction) and the experiment's name; or one line saying every run is stored already.

    Complete runs are skipped (``force`` recomputes them, and lets ``out`` be a folder the
    toolkit did not make); a corrupt or truncated run folder is reported (a warning), set
    aside and recomputed. Each finished run is written atomically as soon as it arrives, so a
    killed experiment loses only the runs in flight. The folder is locked meanwhile: a second
    process on the same folder waits, then finds the runs done.
    """
    with claim_output(out, force=force):
        return _run_experiment(
            experiment,
            out,
            backend=backend,
            workers=workers,
            address=address,
            force=force,
            progress=progress,
            temp_dir=temp_dir,
            section=section,
        )


def _run_experiment(
    experiment: Experiment,
    out: str | Path,
    *,
    backend: str,
    workers: int | None,
    address: str | None,
    force: bool,
    progress: bool,
    temp_dir: str | None,
    section: str | None = None,
) -> ExperimentReport:
    runner = make_backend(backend, workers=workers, address=address, temp_dir=temp_dir)
    store = ResultStore(out)
    store.clean_temporary()
    report = ExperimentReport(Path(out))
    todo: list[RunSpec] = []
    for spec in experiment.runs:
        reason = store.check(spec.id)
        if reason is None and not force:
            report.skipped.append(spec.id)
            continue
        if reason not in (None, "missing"):
            report.corrupt.append(Problem(spec.id, reason))
            warnings.warn(
                f"{store.path(spec.id)}: {reason}; set aside and recomputed",
                QGreedyUCBWarning,
                stacklevel=3,
            )
            store.discard(spec.id)
        todo.append(spec)
    optimal = optimal_for(todo)
    tasks = [(spec, optimal[optimal_key(spec)]) for spec in todo]
    by_id = {spec.id: spec for spec in todo}
    from tqdm import tqdm

    desc = experiment.name if section is None else f"{section} {experiment.name}"
    if progress and not todo:
        progress_line(f"{desc}: all {len(experiment.runs)} runs stored already")
    bar = tqdm(
        total=sum(s.steps for s in todo),
        unit="step",
        unit_scale=True,
        desc=desc,
        file=sys.stderr,
        disable=not progress or not todo,
        dynamic_ncols=True,
    )
    try:
        for run_id, trace, wall in runner.map(tasks, progress=bar.update):
            store.write(by_id[run_id], trace, wall)
            report.computed.append(run_id)
            bar.set_postfix_str(
                f"{len(report.computed)}/{len(todo)} runs"
                + (f", {len(report.skipped)} stored" if report.skipped else "")
            )
    finally:
        bar.close()
    store.write_manifest(experiment.name, experiment.source, len(experiment.runs))
    return report
