"""The studies: ``reproduce``, ``frontier``, ``budget`` and ``traffic``."""

from __future__ import annotations

import click

from ..experiments.backends import BACKENDS
from .options import check_range, json_option, parse_count, study_options, study_size
from .render import emit_json, show_study


@click.command()
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^7 steps, 5 seeds (under 2 minutes on 2 cores) [default].",
)
@click.option("--full", "mode", flag_value="full", help="10^7 steps, 20 seeds, as the paper.")
@click.option(
    "--out",
    default="reproduction",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, figures, report.",
)
@click.option("--force", is_flag=True, help="Write into a folder the toolkit did not create.")
@click.option("--backend", type=click.Choice(BACKENDS), default="local", show_default=True)
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def reproduce(
    mode: str,
    out: str,
    force: bool,
    backend: str,
    workers: int | None,
    steps: str | None,
    seeds: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Run the paper's Section 5 and write a report of where its claims hold."""
    from ..experiments.store import claim_output
    from ..learn.runner import MAX_SEEDS, MAX_STEPS
    from ..studies.paper import claims_rows
    from ..studies.paper import reproduce as run_reproduction

    if seeds is not None:
        check_range("seeds", seeds, 1, MAX_SEEDS)
    n_steps = None if steps is None else parse_count("steps", steps, MAX_STEPS)
    with claim_output(out, force=force):
        rep = run_reproduction(
            out,
            mode=mode,
            backend=backend,
            workers=workers,
            steps=n_steps,
            seeds=seeds,
            progress=not no_progress,
        )
    if as_json:
        emit_json(
            {
                "report": str(rep.report_md),
                "html": str(rep.report_html),
                "seconds": rep.seconds,
                "claims": [c.__dict__ for c in rep.claims],
                "figures": {k: str(v) for k, v in rep.figures.items()},
            }
        )
        return
    for row in claims_rows(rep.claims):
        click.echo(f"- {row[0]}\n    paper: {row[1]}\n    here:  {row[2]}\n    {row[3]}")
    click.echo(f"report: {rep.report_md} and {rep.report_html} ({rep.seconds:.0f} s)")


@click.command()
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^6 steps, 5 seeds (under a minute on 2 cores) [default].",
)
@click.option(
    "--full", "mode", flag_value="full", help="10^7 steps, 20 seeds (about 10 minutes on 2 cores)."
)
@click.option(
    "--out",
    default="frontier",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figures.",
)
@click.option(
    "--system",
    "systems",
    multiple=True,
    help="Only these systems (repeatable): B12, B10-drop, B50 [default: all].",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable) [default: all but 'fixed'].",
)
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def frontier(
    mode: str,
    out: str,
    systems: tuple[str, ...],
    learners: tuple[str, ...],
    steps: str | None,
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Every learner on the paper's systems and a larger one, by coupled regret.

    Coupled regret: the rewards of the exact optimal policy run on the same arrivals minus
    the learner's (no arrival noise). The table (frontier.md, .csv, .json) gives it at each
    decade with 95% intervals, its log-log slope over the last two decades, the share of
    seeds ending optimal and the speed; figures/frontier_<system>.png draws it. Finished
    runs are kept: running again resumes.
    """
    from ..studies.frontier import run_frontier, to_markdown

    n_steps = study_size(steps, seeds)
    result = run_frontier(
        out,
        mode=mode,
        steps=n_steps,
        seeds=seeds,
        systems=list(systems) or None,
        learners=list(learners) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    show_study(result, to_markdown(result.rows), as_json)


@click.command("budget")
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="10^6 steps, 3 seeds (about a minute on 2 cores) [default].",
)
@click.option(
    "--full",
    "mode",
    flag_value="full",
    help="10^7 steps, 10 seeds: the targets (about 3 minutes on 2 cores).",
)
@click.option(
    "--out",
    default="budget",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figures.",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable): qgreedyucb, qlearning, arl, rlearning, "
    "differential, certainty [default: all].",
)
@click.option(
    "--rule",
    "rules",
    multiple=True,
    type=click.Choice(["queue", "dual", "pid"]),
    help="Only these multiplier rules (repeatable) [default: all three].",
)
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def budget(
    mode: str,
    out: str,
    learners: tuple[str, ...],
    rules: tuple[str, ...],
    steps: str | None,
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Every constrained learner under a power budget against the exact P1 optimum.

    On B=12, M=5, C=5, alpha=0.4 with E = 6 and E = 7: each model-free learner under each
    multiplier rule and certainty (the P1 LP of its estimate). The table (budget.md, .csv,
    .json) gives the delay and power excess over D*(E) and E with 95% intervals, the worst
    seed, the learned multiplier against lambda*, the speed and whether the targets hold;
    figures/budget_delay_power.png and budget_multiplier.png draw the paths. Finished runs
    are kept: running again resumes.
    """
    from ..studies.budget import run_budget, to_markdown

    n_steps = study_size(steps, seeds)
    result = run_budget(
        out,
        mode=mode,
        steps=n_steps,
        seeds=seeds,
        learners=list(learners) or None,
        rules=list(rules) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    show_study(result, to_markdown(result.rows), as_json)


@click.command("traffic")
@click.option(
    "--quick",
    "mode",
    flag_value="quick",
    default=True,
    help="3 seeds, phases of 3e5 slots (under a minute on 2 cores) [default].",
)
@click.option(
    "--full",
    "mode",
    flag_value="full",
    help="10 seeds, the shipped phases of 3e6 slots: the targets.",
)
@click.option(
    "--out",
    default="traffic",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for results, table, figure.",
)
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable): qgreedyucb, qlearning, arl, rlearning, "
    "differential, certainty [default: all].",
)
@click.option(
    "--adapt",
    "variants",
    multiple=True,
    type=click.Choice(["none", "window", "restart"]),
    help="Only these adapt variants (repeatable) [default: all three].",
)
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@study_options
def traffic(
    mode: str,
    out: str,
    learners: tuple[str, ...],
    variants: tuple[str, ...],
    seeds: int | None,
    force: bool,
    backend: str,
    workers: int | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Changing traffic: every learner, plain and adaptive, on the shipped schedule.

    B=12, M=5, C=5 with alpha 0.3, 0.5, 0.4 for 3e6 slots each (experiments/
    changing_traffic.toml). The table (traffic.md, .csv, .json) gives, per phase, the seeds
    back on the phase's optimum within 1e5 slots, the total coupled regret against the
    phase-wise optimum, and on how many seeds an adaptive variant beats the plain learner;
    figures/phases_*.png draws the average reward since each phase began. Finished runs are
    kept: running again resumes.
    """
    from ..studies.traffic import run_traffic, to_markdown

    study_size(None, seeds)
    result = run_traffic(
        out,
        mode=mode,
        seeds=seeds,
        learners=list(learners) or None,
        variants=list(variants) or None,
        backend=backend,
        workers=workers,
        progress=not no_progress,
        force=force,
    )
    show_study(result, to_markdown(result.rows), as_json)
