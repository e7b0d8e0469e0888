"""Tuning: ``tune``."""

from __future__ import annotations

from typing import Any

import click

from ..errors import QGreedyUCBError
from ..learn import ALGORITHMS
from ..learn.constrained import BudgetSettings
from ..system import QueueSystem
from .learning import POWER_BUDGET_HELP
from .options import (
    WHOLE,
    algorithm_option,
    json_option,
    parse_count,
    settings_options,
    system_options,
)
from .render import emit_json


@click.command()
@system_options(schedule=True)
@algorithm_option("Learner to tune.")
@click.option("--trials", default=100, show_default=True, type=WHOLE, help="Trials in the study.")
@click.option("--steps", default="1e6", show_default=True, help="Slots per run (1e7 is fine).")
@click.option("--seeds", default=5, show_default=True, type=WHOLE, help="Tuning seeds a trial.")
@click.option("--seed", "seed0", default=0, show_default=True, type=WHOLE, help="First seed.")
@click.option(
    "--held-out",
    default=10,
    show_default=True,
    type=WHOLE,
    help="Seeds after the tuning ones on which the best settings and the defaults are re-run.",
)
@click.option(
    "--objective",
    default="coupled_regret",
    show_default=True,
    help="What a trial minimises: coupled_regret, converged_at or final_gap (mean over seeds).",
)
@click.option(
    "--space",
    default=None,
    help="Settings to search, e.g. 'sigma=0.01:10:log,phi=0.1:10:log,theta=1,step=harmonic|power' "
    "[default: every setting that declares a range].",
)
@click.option(
    "--storage",
    default=None,
    help="Optuna storage URL shared by concurrent tune processes (sqlite:///..., "
    "postgresql://..., journal:FILE) [default: sqlite in --out].",
)
@click.option("--study", "study_name", default=None, help="Study name [default: from the setup].")
@click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores].")
@click.option(
    "--out",
    default="tune",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for the study's storage, its runs, table and figures.",
)
@click.option("--force", is_flag=True, help="Write into a folder the toolkit did not create.")
@settings_options([(a.name, a.settings) for a in ALGORITHMS.values()], owners=True)
@settings_options([("", BudgetSettings)], helps={"power_budget": POWER_BUDGET_HELP})
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def tune(
    system: QueueSystem,
    steps: str,
    study_name: str | None,
    no_progress: bool,
    as_json: bool,
    setting_values: dict[str, Any],
    **options: Any,
) -> None:
    """Tune a learner's settings on Optuna (TPE, median pruning), then test the best on
    held-out seeds.

    Each trial runs the learner from --seeds seeds, reports the objective at 1e3, 1e4, ...
    slots (a hopeless trial is pruned) and ends with its mean at --steps. The search space is
    every setting of the learner that declares a range (and, with --power-budget, its
    multiplier rule's gains); --space replaces it, and a setting given as an option is held
    at that value. The study lives in --storage (SQLite in --out by default): a killed tune
    resumes it without repeating finished trials, and several tune processes pointed at one
    storage share it. At the end the best settings and the defaults are run on --held-out
    seeds no trial saw; the table (tune.md), tune.json and the figures (optimisation
    history, fANOVA importances) are in --out.
    """
    import importlib.util

    missing = [m for m in ("optuna", "sklearn") if importlib.util.find_spec(m) is None]
    if missing:  # the extra, refused before anything is made
        raise QGreedyUCBError(
            f"tune needs Optuna and scikit-learn ({', '.join(missing)} not installed): "
            "pip install 'qgreedyucb[tune]'"
        )
    from ..tune import tune as run_tune

    result = run_tune(
        system,
        fixed=setting_values,
        steps=parse_count("steps", steps, 10**10),
        study=study_name,
        progress=not no_progress,
        **options,
    )
    if as_json:
        emit_json(result.to_dict())
        return
    click.echo((result.out / "tune.md").read_text().rstrip())
    click.echo(f"\nwrote {result.out / 'tune.md'}, tune.json and {len(result.figures)} figures")
