"""The paper reproduction: run Section 5's experiments, put each claim beside what we measure.

``qgreedyucb reproduce`` runs the experiment files shipped in ``paper/`` (this package's
``experiments/`` folder) through the experiments machinery (so a killed reproduction resumes),
solves the exact problems, draws the figures and writes ``report.md`` and a self-contained
``report.html``. Every exact number in the report comes from the solvers and every learned
one from the results store; the only literals are the paper's own printed values.
"""

from __future__ import annotations

import contextlib
import math
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ... import plots
from ...errors import QGreedyUCBError
from ...experiments import load_results, parse_experiment, run_experiment
from ...experiments.backends import warm_loops
from ...experiments.execute import progress_line, write_tables
from ...experiments.figures import draw_task, figure_tasks
from ...experiments.store import ResultStore, claim_output
from ...io import output_folder, write_json_atomic, write_text_atomic
from ...learn.constrained import BudgetSettings
from ...parallel import check_workers, map_unordered
from ...solve import evaluate, threshold_policies, tradeoff_curve
from ...system import QueueSystem
from .. import budget as powerbudget
from .. import frontier, manyusers, stepsize, traffic
from .claims import Evidence, build_claims, exact_answers
from .document import Reproduction, report_blocks, to_html, to_markdown

PAPER_FILES = ("paper_b12.toml", "paper_b10_drop.toml", "paper_fig6_alpha.toml")
MODES = {"quick": {"steps": 10_000_000, "seeds": 5}, "full": {"steps": 10_000_000, "seeds": 20}}


def paper_experiment(name: str, steps: int | None = None, seeds: int | None = None) -> Any:
    """One of the shipped paper experiment files, optionally cut to ``steps`` and ``seeds``."""
    text = resources.files("qgreedyucb.studies.paper").joinpath("experiments", name).read_text()
    data = tomllib.loads(text)
    if steps is not None:
        data["run"]["steps"] = int(steps)
    if seeds is not None:
        data["run"]["seeds"] = int(seeds)
    return parse_experiment(data, f"paper/{name}")


FRONTIER_SYSTEMS = ("B12", "B10-drop")  # the frontier's systems that are the paper's
TRAFFIC_STEPS = 9_000_000  # the shipped schedule's length; shorter reproductions scale it


@dataclass
class ReproductionPlan:
    """What a reproduction runs: the paper's three experiments and the studies' that the
    report reads (the frontier on the paper's systems, the budget, changing traffic, the
    step-size rules on the paper's systems)."""

    label: str  # the mode, or "custom" when steps or seeds override it
    steps: int
    seeds: int
    paper: list[Any]
    frontier: list[Any]
    budget: Any
    traffic: Any
    stepsize: list[Any]
    manyusers: list[Any]  # the many-users study's points (their store: OUT/manyusers/results)

    def experiments(self) -> list[Any]:
        """Every experiment, in the order they run."""
        return [*self.paper, *self.frontier, self.budget, self.traffic, *self.stepsize]


def plan_reproduction(
    mode: str = "quick", steps: int | None = None, seeds: int | None = None
) -> ReproductionPlan:
    """The experiments of ``mode`` (``steps``, ``seeds``: override it; a shorter run cuts
    the changing-traffic schedule in proportion)."""
    if mode not in MODES:
        raise QGreedyUCBError(f"mode={mode!r}: allowed: {', '.join(MODES)}")
    n_steps = MODES[mode]["steps"] if steps is None else steps
    n_seeds = MODES[mode]["seeds"] if seeds is None else seeds
    label = mode if (n_steps, n_seeds) == (MODES[mode]["steps"], MODES[mode]["seeds"]) else "custom"
    return ReproductionPlan(
        label=label,
        steps=n_steps,
        seeds=n_seeds,
        paper=[paper_experiment(name, n_steps, n_seeds) for name in PAPER_FILES],
        frontier=frontier.experiments(
            n_steps, n_seeds, {k: frontier.SYSTEMS[k] for k in FRONTIER_SYSTEMS}
        ),
        budget=powerbudget.experiment(
            n_steps,
            n_seeds,
            powerbudget.REPORT_LEARNERS,
            [BudgetSettings(power_budget=1.0).multiplier_rule],
            name="budget",
        ),
        traffic=traffic.experiment(
            n_seeds, min(1.0, n_steps / TRAFFIC_STEPS), name="changing_traffic"
        ),
        stepsize=stepsize.experiments(
            n_steps,
            n_seeds,
            {k: frontier.SYSTEMS[k] for k in FRONTIER_SYSTEMS},
            variants=stepsize.REPORT_VARIANTS,
        ),
        manyusers=manyusers.report_points(mode, steps, seeds),
    )


def reproduce(
    out: str | Path = "reproduction",
    *,
    mode: str = "quick",
    steps: int | None = None,
    seeds: int | None = None,
    backend: str = "local",
    workers: int | None = None,
    progress: bool = True,
) -> Reproduction:
    """Run the paper's experiments into ``out`` and write the report.

    Args:
        mode: ``"quick"`` (10^7 steps, 5 seeds) or ``"full"`` (10^7 steps, 20 seeds).
        steps: overrides the mode's steps (a tiny reproduction for tests); the report then
            says "custom" and the steps and seeds it used.
        seeds: overrides the mode's seeds, likewise.
    """
    start = time.perf_counter()
    out = output_folder(out)
    plan = plan_reproduction(mode, steps, seeds)
    local_workers = check_workers(workers) if backend == "local" else None
    timing = Timing(local_workers)
    with claim_output(out, kind="reproduction"):
        if local_workers is not None:
            with timing.part("compiling the loops (in parallel; read from the loop cache)"):
                warm_loops([r for e in plan.experiments() for r in e.runs], local_workers)
                manyusers.warm_loops(plan.manyusers, local_workers)
        _simulate(plan, out, timing, backend=backend, workers=workers, progress=progress)
        read = _read(out, plan, timing, local_workers or check_workers(None))
        rep = Reproduction(
            out, read["claims"], read["figures"], time.perf_counter() - start, timing=timing.rows
        )
        blocks = report_blocks(
            rep,
            read["exact"],
            plan.paper,
            plan.label,
            plan.steps,
            plan.seeds,
            read["summary"],
            read["frontier_rows"],
            read["budget_rows"],
            read["traffic_rows"],
            read["stepsize_rows"],
            read["manyusers_rows"],
        )
        write_text_atomic(rep.report_md, to_markdown(blocks))
        write_text_atomic(rep.report_html, to_html(blocks, "qgreedyucb reproduction"))
        write_json_atomic(out / "claims.json", [c.__dict__ for c in rep.claims])
        write_json_atomic(out / "timing.json", {"seconds": rep.seconds, "parts": rep.timing})
    return rep


def _simulate(
    plan: ReproductionPlan,
    out: Path,
    timing: Timing,
    *,
    backend: str,
    workers: int | None,
    progress: bool,
) -> None:
    """Every experiment of the plan into ``out/results``, each a timed part."""
    experiments = plan.experiments()
    n = len(experiments) + 1
    for i, exp in enumerate(experiments, 1):
        with timing.part(exp.name) as part:
            done = run_experiment(
                exp,
                out / "results",
                backend=backend,
                workers=workers,
                progress=progress,
                section=f"[{i}/{n}]",
            )
            part.simulated(ResultStore(out / "results"), done.computed)
    if plan.manyusers:
        with timing.part("many users") as part:
            records = manyusers.run_points(
                plan.manyusers, out / "manyusers" / "results", backend=backend, workers=workers,
                progress=progress
            )  # fmt: skip
            part.runs = len(records)
            part.steps = sum(r["n_users"] * r["point"]["steps"] for r in records)
            part.loop_seconds = sum(r["seconds"] for r in records)
            part.other_seconds = sum(r["simulated_seconds"] for r in records)
    if progress:
        progress_line(f"[{n}/{n}] the exact answers, tables, figures and the report")


class Timing:
    """The reproduction's wall time by part, and for each simulation part its lower bound:
    the loop time of the runs it computed (their steps at the rate each run measured, the
    loop only), spread over the workers (``bound_seconds``); and with the rest of its
    simulation (``simulated_bound_seconds``: a many-user run also simulates its reference
    rule on the same arrivals and scores its learned rules by simulation, where a single
    queue's loop steps the optimal policy beside the learner)."""

    def __init__(self, workers: int | None) -> None:
        self.workers = workers
        self.rows: list[dict[str, Any]] = []

    @contextlib.contextmanager
    def part(self, name: str) -> Iterator[_Part]:
        """Time the block as the part ``name``."""
        part = _Part(name)
        start = time.perf_counter()
        try:
            yield part
        finally:
            row: dict[str, Any] = {"part": name, "seconds": time.perf_counter() - start}
            if part.tasks:
                row["tasks"] = part.tasks
            if part.runs is not None:
                row["runs"] = part.runs
                row["steps"] = part.steps
                row["loop_seconds"] = part.loop_seconds
                row["simulated_seconds"] = part.other_seconds
                if self.workers:
                    row["bound_seconds"] = part.loop_seconds / self.workers
                    row["simulated_bound_seconds"] = (
                        part.loop_seconds + part.other_seconds
                    ) / self.workers
            self.rows.append(row)


@dataclass
class _Part:
    name: str
    runs: int | None = None
    steps: int = 0
    loop_seconds: float = 0.0
    other_seconds: float = 0.0  # the runs' simulation beyond their learners' loops
    tasks: dict[str, float] = field(default_factory=dict)  # a parallel part's own tasks

    def simulated(self, store: ResultStore, run_ids: list[str]) -> None:
        """The runs this part computed (read back from the store)."""
        self.runs = len(run_ids)
        for run_id in run_ids:
            summary = store.summary(run_id)
            self.steps += int(summary["steps"])
            rate = float(summary["steps_per_second"])
            if rate > 0 and math.isfinite(rate):
                self.loop_seconds += int(summary["steps"]) / rate


def _read(out: Path, plan: ReproductionPlan, timing: Timing, workers: int) -> dict[str, Any]:
    """The results read, each a timed part: the paper's runs loaded and the exact answers;
    then every table and figure, drawn in parallel (:func:`_post_tasks`, on ``workers``
    processes, the longest first; each task's own seconds under ``tasks`` in its part's
    row); then the evidence and the claims."""
    results = out / "results"
    with timing.part("the paper's runs loaded, the exact answers"):
        runs, checkpoints = load_results(results, ids=[r.id for e in plan.paper for r in e.runs])
        exact = exact_answers()
    tasks = _post_tasks(out, plan, exact, runs, checkpoints)
    done: dict[str, Any] = {}
    with timing.part("the tables and figures (in parallel)") as part:
        for _, (name, value, seconds) in map_unordered(_post_task, tasks, workers=workers):
            done[name] = value
            part.tasks[name] = seconds
    with timing.part("the evidence and the claims"):
        summary, paired = done["tables"]
        main_runs = runs[runs["system"].isin([exact["b12"]["system"], exact["b10_drop"]["system"]])]
        main_cp = checkpoints[checkpoints["id"].isin(main_runs["id"])]
        evidence = Evidence.of(
            main_runs,
            main_cp,
            summary[summary["group"].isin(main_runs["group"])],
            paired[paired["system"].isin(main_runs["system"])],
        )
        budget_rows, budget_figures = done["budget"]
        traffic_rows, traffic_figures = done["traffic"]
        claims = build_claims(exact, main_runs, main_cp, evidence, budget_rows, traffic_rows)
    drawn = [path for t in tasks if t[0] == "results" for path in done[_task_name(t)]]
    frontier_rows, frontier_figures = done["frontier"]
    stepsize_rows, stepsize_figures = done["stepsize"]
    manyusers_rows, manyusers_figures = done.get("manyusers", ([], []))
    figures = {"fig2_tradeoff": done["fig2"]}
    for path in [
        *drawn,
        *frontier_figures,
        *budget_figures,
        *traffic_figures,
        *stepsize_figures,
        *manyusers_figures,
    ]:
        if path.suffix == ".png":
            figures[path.stem] = path
    return {
        "claims": claims,
        "summary": summary,
        "exact": exact,
        "figures": figures,
        "frontier_rows": frontier_rows,
        "budget_rows": budget_rows,
        "traffic_rows": traffic_rows,
        "stepsize_rows": stepsize_rows,
        "manyusers_rows": manyusers_rows,
    }


def _post_tasks(
    out: Path, plan: ReproductionPlan, exact: dict[str, Any], runs: Any, checkpoints: Any
) -> list[tuple[Any, ...]]:
    """Every table and figure of the report as an independent task for :func:`_post_task`,
    the longest first: the paper's tables (bootstrap intervals, paired differences), each
    study's tables and figures, the paper's Fig. 2 and the results' figures
    (:func:`~qgreedyucb.experiments.figures.figure_tasks`)."""
    results, figdir = out / "results", out / "figures"
    tasks: list[tuple[Any, ...]] = [
        ("results", task) for task in figure_tasks(results, figdir, runs, checkpoints)
    ]
    tasks += [
        ("stepsize", out, results, plan.stepsize, figdir),
        ("budget", out, results, plan.budget, figdir),
        ("frontier", out, results, plan.frontier, plan.steps, plan.seeds, figdir),
        ("tables", out, runs, checkpoints),
        ("traffic", out, results, plan.traffic, figdir),
        ("fig2", figdir, exact["b6"]["policy"]),
    ]
    if plan.manyusers:
        tasks.append(("manyusers", out, plan.manyusers, figdir))
    return tasks


def _task_name(task: tuple[Any, ...]) -> str:
    """A task's name: its kind, and a results figure task's system too."""
    if task[0] != "results":
        return str(task[0])
    inner = task[1]
    return "results: " + ("sweeps" if inner[0] == "sweeps" else inner[1][0][0])


def _post_task(task: tuple[Any, ...]) -> tuple[str, Any, float]:
    """One task of :func:`_post_tasks`: its name, what it returns, and its seconds."""
    start = time.perf_counter()
    kind, args = task[0], task[1:]
    value: Any
    if kind == "results":
        value = draw_task(args[0])
    elif kind == "tables":
        value = write_tables(*args)
    elif kind == "budget":
        value = powerbudget.write_budget(*args)
    elif kind == "traffic":
        value = traffic.write_traffic(*args)
    elif kind == "stepsize":
        value = stepsize.write_stepsize(*args)
    elif kind == "frontier":
        value = frontier.write_frontier(*args)
    elif kind == "manyusers":
        out, points, figdir = args
        value = manyusers.STUDY.write(
            out / "manyusers", out / "manyusers" / "results", points, figdir
        )
    elif kind == "fig2":
        value = _fig2(*args)
    else:
        raise ValueError(f"task={kind!r}: not a reproduction task")
    return _task_name(task), value, time.perf_counter() - start


def _fig2(figdir: Path, policy: list[int]) -> Path:
    """The paper's Fig. 2: the delay-power plane of B = 6 with the lambda = 1 optimum."""
    b6_system = QueueSystem(6, 3, 3, 0.4, 1.0)
    b6 = b6_system.mdp()
    opt6 = evaluate(b6, np.asarray(policy))
    ax = plots.tradeoff_plot(
        tradeoff_curve(b6),
        threshold_policies(b6),
        title=b6_system.title(),
        marked=[("λ = 1 optimum", opt6.power, opt6.cost)],
    )
    return plots.save_figure(ax, figdir / "fig2_tradeoff")[0]
