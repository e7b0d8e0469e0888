"""``qgreedyucb tune``: a tuning study on Optuna, resumable, shared by concurrent processes,
and honest about what it found.

:func:`tune` checks everything (the learner's settings, the space, the objective, the storage,
a study of the same name made for another setup) before any trial runs; runs the trials that the
study still lacks on local cores (each worker process asks the shared storage for its next
trial, so several ``tune`` processes on one storage, on one machine or many, share the study);
then re-runs the best settings and the defaults on held-out seeds that no trial saw and writes
the table (``tune.md``, ``tune.json``) and figures (the optimisation history and fANOVA's
parameter importances) into the output folder, which also holds the study's SQLite storage
(by default) and every run, in an ordinary results store (``OUT/results``).
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.aggregate import bootstrap_ci
from ..experiments.execute import optimal_for, run_experiment
from ..experiments.spec import parse_experiment
from ..experiments.store import ResultStore, claim_output
from ..io import output_folder, write_json_atomic, write_text_atomic
from ..learn.runner import MAX_SEEDS, MAX_STEPS, warm_up
from ..parallel import check_workers, map_unordered
from ..system import QueueSystem
from .space import Space, parse_space
from .trials import (
    OBJECTIVE_HELP,
    OBJECTIVES,
    TuneSetup,
    close_storage,
    curve_of_stored,
    finished,
    objective_value,
    open_storage,
    recover,
    running,
    storage_url,
    work,
)

MAX_TRIALS = 100_000
SAMPLER_SEED = 0  # worker i's TPE sampler starts from seed SAMPLER_SEED + i


@dataclass
class TuneResult:
    """What a tuning study found: the best settings, its trials, the held-out comparison and
    the files written."""

    out: Path
    study: str
    storage: str
    objective: str
    best: dict[str, Any]
    best_value: float
    trials: int
    complete: int
    pruned: int
    ran: int
    held_out: dict[str, Any]
    importances: dict[str, float]
    figures: list[Path] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """What ``tune --json`` prints."""
        return {
            "out": str(self.out),
            "study": self.study,
            "storage": self.storage,
            "objective": self.objective,
            "best": self.best,
            "best_value": self.best_value,
            "trials": self.trials,
            "complete": self.complete,
            "pruned": self.pruned,
            "ran": self.ran,
            "held_out": self.held_out,
            "importances": self.importances,
            "figures": [str(p) for p in self.figures],
            "table": str(self.out / "tune.md"),
            "seconds": self.seconds,
        }


def _check_sizes(objective: str, trials: int, seeds: int, held_out: int, seed0: int) -> None:
    if objective not in OBJECTIVES:
        raise QGreedyUCBError(f"--objective={objective!r}: allowed: {', '.join(OBJECTIVES)}")
    for name, value, low, high in (
        ("trials", trials, 1, MAX_TRIALS),
        ("seeds", seeds, 1, MAX_SEEDS),
        ("held_out", held_out, 1, MAX_SEEDS),
        ("seed", seed0, 0, 2**62),
    ):
        if not low <= value <= high:
            raise QGreedyUCBError(f"--{name.replace('_', '-')}={value}: allowed: {low} to {high}")


def make_setup(
    system: QueueSystem,
    algorithm: str,
    fixed: dict[str, Any],
    *,
    phases: list[tuple[Any, ...]] | None,
    space: str | None,
    steps: int,
    seeds: int,
    held_out: int,
    seed0: int,
    objective: str,
    checkpoints_per_decade: int = 20,
) -> tuple[TuneSetup, Any]:
    """The study's setup and space, every part checked (the learner and its fixed settings
    against the system, as an experiment file is)."""
    _check_sizes(objective, trials=1, seeds=seeds, held_out=held_out, seed0=seed0)
    if not 1 <= steps <= MAX_STEPS:
        raise QGreedyUCBError(f"--steps={steps}: allowed: 1 to {MAX_STEPS:.0e}")
    described = system.as_dict()
    if phases is not None:
        del described["alpha"]
        described["alpha_schedule"] = [list(p) for p in phases]
    exp = parse_experiment(
        {
            "name": "tune",
            "system": described,
            "algorithms": [{"name": algorithm, **fixed}],
            "run": {"steps": steps, "seeds": 1, "checkpoints_per_decade": checkpoints_per_decade},
        },
        "tune",
    )
    spec = exp.runs[0]
    if phases is not None and len(phases[0]) > 2:
        fixed = {**fixed, "power_budget": spec.settings["power_budget"]}
    space_of = parse_space(space, algorithm, fixed)
    setup = TuneSetup(
        system=spec.system,
        algorithm=algorithm,
        fixed=dict(fixed),
        space=space_of.texts(),
        steps=steps,
        seeds=list(range(seed0, seed0 + seeds)),
        held_out=list(range(seed0 + seeds, seed0 + seeds + held_out)),
        objective=objective,
        checkpoints_per_decade=checkpoints_per_decade,
    )
    return setup, space_of


def study_name(setup: TuneSetup) -> str:
    """The default study name: the learner, the system and a digest of the whole setup (the
    same command finds the same study)."""
    label = setup.spec(setup.flat({}), setup.seeds[0]).label
    digest = hashlib.sha256(setup.to_json().encode()).hexdigest()[:8]
    return f"{setup.algorithm}_{label}_{setup.objective}_{digest}"


def open_study(setup: TuneSetup, url: str, name: str) -> Any:
    """Create the study or load it; one made for another setup is refused, naming what
    differs."""
    import json

    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    storage = open_storage(url)
    try:
        study = optuna.create_study(
            study_name=name, storage=storage, direction="minimize", load_if_exists=True
        )
    except Exception as exc:
        raise QGreedyUCBError(
            f"--storage={url!r}: the study {name!r} cannot be made or read "
            f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})"
        ) from None
    mine = setup.to_json()
    theirs = study.user_attrs.get("setup")
    if theirs is None:
        study.set_user_attr("setup", mine)
    elif theirs != mine:
        a, b = json.loads(theirs), json.loads(mine)
        differ = [k for k in a if a[k] != b.get(k)]
        raise QGreedyUCBError(
            f"--study={name!r}: made for another setup (it differs in {', '.join(differ)}: "
            f"{', '.join(f'{k}={a[k]!r}' for k in differ)}); give another --study, or the "
            "same options"
        )
    return storage, study


def tune(
    system: QueueSystem,
    algorithm: str,
    *,
    fixed: dict[str, Any] | None = None,
    phases: list[tuple[Any, ...]] | None = None,
    space: str | None = None,
    trials: int = 100,
    steps: int = 10**6,
    seeds: int = 5,
    seed0: int = 0,
    held_out: int = 10,
    objective: str = "coupled_regret",
    storage: str | None = None,
    study: str | None = None,
    workers: int | None = None,
    out: str | Path = "tune",
    force: bool = False,
    progress: bool = True,
) -> TuneResult:
    """Tune ``algorithm`` on ``system`` (see the module text): ``trials`` in the study in all
    (a resumed study runs only those it lacks), each over ``seeds`` seeds of ``steps`` slots,
    scored by ``objective``; then the best settings and the defaults on ``held_out`` other
    seeds. ``fixed``: settings held at these values (a power budget makes it the constrained
    form; its rule's gains are then tunable too)."""
    start = time.perf_counter()
    _check_sizes(objective, trials, seeds, held_out, seed0)
    setup, space_of = make_setup(
        system,
        algorithm,
        dict(fixed or {}),
        phases=phases,
        space=space,
        steps=steps,
        seeds=seeds,
        held_out=held_out,
        seed0=seed0,
        objective=objective,
    )
    n_workers = check_workers(workers)
    root = output_folder(out)
    if storage is not None:  # a URL that cannot be opened is refused before the folder is made
        close_storage(open_storage(storage))
    with claim_output(root, force=force, kind="tune"), claim_output(root / "results"):
        pass  # both folders are ours (their manifests written); trials write runs atomically
    url = storage_url(storage, root)
    name = study or study_name(setup)
    handle, opened = open_study(setup, url, name)
    recover(opened)
    remaining = trials - finished(opened) - running(opened)
    close_storage(handle)
    ran = 0
    if remaining > 0:
        ran = _run_trials(setup, space_of, url, name, root, trials, remaining, n_workers, progress)
    return _report(setup, space_of, (url, name), root, ran, start, progress, workers)


def _run_trials(
    setup: TuneSetup,
    space: Any,
    url: str,
    name: str,
    root: Path,
    target: int,
    remaining: int,
    workers: int,
    progress: bool,
) -> int:
    """The trials the study lacks, on ``workers`` local processes; the trials they ended."""
    from tqdm import tqdm

    spec = setup.spec(setup.flat({}), setup.seeds[0])
    optimal = optimal_for([spec])
    (value,) = optimal.values()
    n = min(workers, remaining)
    tasks = [(setup, space, url, name, root, value, target, SAMPLER_SEED + i) for i in range(n)]
    bar = tqdm(
        total=remaining * len(setup.seeds) * setup.steps,
        desc=f"tune: {remaining} trials",
        unit="step",
        unit_scale=True,
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    budget = "power_budget" in setup.fixed
    choices = spec.learner()[0].choice_items()  # a trial of other choices compiles its own
    try:
        return sum(
            ended
            for _, ended in map_unordered(
                work,
                tasks,
                workers=n,
                progress=bar.update,
                warm=lambda: warm_up(setup.algorithm, budget, False, choices),
            )
        )
    finally:
        bar.close()


def held_out_runs(
    setup: TuneSetup, best: dict[str, Any], root: Path, workers: int | None, progress: bool
) -> dict[str, Any]:
    """The best settings and the defaults from the held-out seeds (ordinary runs in the
    results store): the objective's mean and 95% bootstrap interval for each, and for their
    difference seed by seed (the same arrivals)."""
    tuned, default = setup.flat(best), setup.flat({})
    described = {k: v for k, v in setup.system.items()}
    exp = parse_experiment(
        {
            "name": "tune_held_out",
            "system": described,
            "algorithms": [{"name": setup.algorithm, **f} for f in (tuned, default)],
            "run": {
                "steps": setup.steps,
                "seeds": len(setup.held_out),
                "seed": setup.held_out[0],
                "checkpoints_per_decade": setup.checkpoints_per_decade,
            },
        },
        "tune",
    )
    run_experiment(exp, root / "results", workers=workers, progress=progress)
    store = ResultStore(root / "results")
    values = {}
    for key, flat in (("tuned", tuned), ("default", default)):
        values[key] = np.array(
            [
                objective_value(
                    setup.objective,
                    curve_of_stored(store, setup.spec(flat, s).id),
                    setup.steps,
                    setup.steps,
                )
                for s in setup.held_out
            ]
        )
    out: dict[str, Any] = {"seeds": setup.held_out}
    for key, v in (*values.items(), ("difference", values["tuned"] - values["default"])):
        mean, low, high = bootstrap_ci(v)
        out[key] = {"mean": mean, "low": low, "high": high}
    out["verdict"] = verdict(out, setup.objective, tuned == default)
    return out


def verdict(held: dict[str, Any], objective: str, same: bool) -> str:
    """One sentence: do the tuned settings beat the defaults on the held-out seeds?"""
    if same:
        return "the best settings found are the defaults"
    d = held["difference"]
    where = f"{objective} {held['tuned']['mean']:.4g} against {held['default']['mean']:.4g}"
    span = f"difference {d['mean']:.4g} [{d['low']:.4g}, {d['high']:.4g}]"
    if d["high"] < 0:
        return f"the tuned settings beat the defaults: {where} ({span})"
    if d["low"] > 0:
        return f"the tuned settings are worse than the defaults: {where} ({span})"
    return f"no difference the held-out seeds can tell: {where} ({span} holds 0)"


def _report(
    setup: TuneSetup,
    space: Space,
    where: tuple[str, str],
    root: Path,
    ran: int,
    start: float,
    progress: bool,
    workers: int | None,
) -> TuneResult:
    import optuna
    from optuna.trial import TrialState

    url, name = where
    storage = open_storage(url)
    study = optuna.load_study(study_name=name, storage=storage)
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    pruned = study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
    if not done:
        raise QGreedyUCBError(
            f"study {name!r}: no trial has completed ({len(pruned)} pruned); run more --trials"
        )
    best_trial = study.best_trial
    best = {**dict(space.fixed), **best_trial.params}
    held = held_out_runs(setup, best, root, workers, progress)
    importances, figures = _figures(study, root)
    close_storage(storage)
    result = TuneResult(
        out=root,
        study=name,
        storage=url,
        objective=setup.objective,
        best=best,
        best_value=float(best_trial.value if best_trial.value is not None else math.nan),
        trials=len(done) + len(pruned),
        complete=len(done),
        pruned=len(pruned),
        ran=ran,
        held_out=held,
        importances=importances,
        figures=figures,
        seconds=time.perf_counter() - start,
    )
    with claim_output(root, kind="tune"):
        write_json_atomic(root / "tune.json", {"setup": asdict(setup), **result.to_dict()})
        write_text_atomic(root / "tune.md", to_markdown(setup, result))
    return result


def _figures(study: Any, root: Path) -> tuple[dict[str, float], list[Path]]:
    """The optimisation history and the parameter importances (Optuna's fANOVA), drawn."""
    import optuna
    from optuna.trial import TrialState

    from .. import plots

    folder = root / "figures"
    folder.mkdir(exist_ok=True)
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    pruned = [
        (t.number, t.intermediate_values[max(t.intermediate_values)])
        for t in study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
        if t.intermediate_values
    ]
    ax = plots.history_plot(
        [t.number for t in done],
        [t.value for t in done],
        pruned,
        ylabel="objective (mean over the tuning seeds)",
        title="tuning history",
    )
    written = plots.save_figure(ax, folder / "history")
    importances: dict[str, float] = {}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            found = optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.FanovaImportanceEvaluator(seed=0)
            )
        importances = {k: float(v) for k, v in found.items()}
    except (ImportError, RuntimeError, ValueError) as exc:  # too few trials, or no sklearn
        warnings.warn(f"parameter importances not computed: {exc}", stacklevel=2)
    if importances:
        ax = plots.importance_plot(importances, title="parameter importances (fANOVA)")
        written += plots.save_figure(ax, folder / "importances")
    return importances, written


def _cell(c: dict[str, float]) -> str:
    return f"{c['mean']:.4g} [{c['low']:.4g}, {c['high']:.4g}]"


def to_markdown(setup: TuneSetup, result: TuneResult) -> str:
    """The study's table: the best settings, the trials, the held-out comparison."""
    held = result.held_out
    lines = [
        f"# Tuning {setup.algorithm}: {result.study}",
        "",
        f"Objective: {setup.objective}, {OBJECTIVE_HELP[setup.objective]}; mean over "
        f"{len(setup.seeds)} tuning seeds of {setup.steps:.0e} slots. Space: "
        f"{', '.join(setup.space)}. {result.trials} trials ({result.complete} complete, "
        f"{result.pruned} pruned; {result.ran} run by the last invocation).",
        "",
        "| settings | " + " | ".join(result.best) + " |",
        "|---|" + "---|" * len(result.best),
        "| tuned | "
        + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in result.best.values())
        + " |",
        "",
        f"On {len(held['seeds'])} held-out seeds ({held['seeds'][0]}..{held['seeds'][-1]}), "
        "mean [95% bootstrap interval]:",
        "",
        "| | tuned | defaults | tuned - defaults (seed by seed) |",
        "|---|---|---|---|",
        f"| {setup.objective} | {_cell(held['tuned'])} | {_cell(held['default'])} | "
        f"{_cell(held['difference'])} |",
        "",
        f"Verdict: {held['verdict']}.",
        "",
    ]
    if result.importances:
        lines += [
            "Parameter importances (fANOVA): "
            + ", ".join(f"{k} {v:.2f}" for k, v in result.importances.items())
            + ".",
            "",
        ]
    return "\n".join(lines)
