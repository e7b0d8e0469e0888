"""The studies: ``reproduce``, ``frontier``, ``budget``, ``traffic``, ``stepsize`` and
``manyusers``."""

from __future__ import annotations

from typing import Any

import click

from .options import study_options, study_size
from .render import emit_json, show_study


@click.command()
@study_options(
    quick="10^7 steps, 5 seeds (under 2 minutes on 2 cores) [default].",
    full="10^7 steps, 20 seeds, as the paper.",
    out="reproduction",
    out_help="Folder for results, figures, report.",
)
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
    from ..studies import paper

    n_steps = study_size(steps, seeds)
    with claim_output(out, force=force):
        rep = paper.reproduce(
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
                "timing": rep.timing,
            }
        )
        return
    for row in paper.claims_rows(rep.claims):
        click.echo(f"- {row[0]}\n    paper: {row[1]}\n    here:  {row[2]}\n    {row[3]}")
    click.echo(f"report: {rep.report_md} and {rep.report_html} ({rep.seconds:.0f} s)")


def run_study(name: str, **options: Any) -> None:
    """A study command's work: the study's run with the command's options (a repeatable
    choice given no value means all), then its table, verdict and files, or its JSON."""
    from ..studies import study

    chosen = study(name)
    common = ("mode", "out", "steps", "seeds", "force", "backend", "workers")
    given = {k: options.pop(k) for k in common if k in options}
    given["steps"] = study_size(given.get("steps"), given.get("seeds"))
    progress, as_json = not options.pop("no_progress"), options.pop("as_json")
    choices: dict[str, Any] = {k: list(v) or None for k, v in options.items()}
    result = chosen.run(given.pop("out"), progress=progress, **given, **choices)
    show_study(result, chosen.to_markdown(result.rows), as_json)


# the frontier's systems, which the frontier and step-size studies choose from
SYSTEMS_OPTION = click.option(
    "--system",
    "systems",
    multiple=True,
    help="Only these systems (repeatable): B12, B10-drop, B50 [default: all].",
)
LEARNERS_HELP = (
    "Only these learners (repeatable): qgreedyucb, qlearning, arl, rlearning, differential, "
    "certainty [default: all]."
)


@click.command()
@SYSTEMS_OPTION
@click.option(
    "--learner",
    "learners",
    multiple=True,
    help="Only these learners (repeatable) [default: all but 'fixed'].",
)
@study_options(
    quick="10^6 steps, 5 seeds (under a minute on 2 cores) [default].",
    full="10^7 steps, 20 seeds (about 10 minutes on 2 cores).",
    out="frontier",
)
def frontier(**options: Any) -> None:
    """Every learner on the paper's systems and a larger one, by coupled regret.

    Coupled regret: the rewards of the exact optimal policy run on the same arrivals minus
    the learner's (no arrival noise). The table (frontier.md, .csv, .json) gives it at each
    decade with 95% intervals, its log-log slope over the last two decades, the share of
    seeds ending optimal and the speed; figures/frontier_<system>.png draws it. Finished
    runs are kept: running again resumes.
    """
    run_study("frontier", **options)


@click.command()
@click.option("--learner", "learners", multiple=True, help=LEARNERS_HELP)
@click.option(
    "--rule",
    "rules",
    multiple=True,
    type=click.Choice(["queue", "dual", "pid"]),
    help="Only these multiplier rules (repeatable) [default: all three].",
)
@study_options(
    quick="10^6 steps, 3 seeds (about a minute on 2 cores) [default].",
    full="10^7 steps, 10 seeds: the targets (about 3 minutes on 2 cores).",
    out="budget",
)
def budget(**options: Any) -> None:
    """Every constrained learner under a power budget against the exact P1 optimum.

    On B=12, M=5, C=5, alpha=0.4 with E = 6 and E = 7: each model-free learner under each
    multiplier rule and certainty (the P1 LP of its estimate). The table (budget.md, .csv,
    .json) gives the delay and power excess over D*(E) and E with 95% intervals, the worst
    seed, the learned multiplier against lambda*, the speed and whether the targets hold;
    figures/budget_delay_power.png and budget_multiplier.png draw the paths. Finished runs
    are kept: running again resumes.
    """
    run_study("budget", **options)


@click.command()
@click.option("--learner", "learners", multiple=True, help=LEARNERS_HELP)
@click.option(
    "--adapt",
    "variants",
    multiple=True,
    type=click.Choice(["none", "window", "restart"]),
    help="Only these adapt variants (repeatable) [default: all three].",
)
@study_options(
    quick="3 seeds, phases of 3e5 slots (under a minute on 2 cores) [default].",
    full="10 seeds, the shipped phases of 3e6 slots: the targets.",
    out="traffic",
    steps=False,
    out_help="Folder for results, table, figure.",
)
def traffic(**options: Any) -> None:
    """Changing traffic: every learner, plain and adaptive, on the shipped schedule.

    B=12, M=5, C=5 with alpha 0.3, 0.5, 0.4 for 3e6 slots each (paper/
    changing_traffic.toml). The table (traffic.md, .csv, .json) gives, per phase, the seeds
    back on the phase's optimum within 1e5 slots, the total coupled regret against the
    phase-wise optimum, and on how many seeds an adaptive variant beats the plain learner;
    figures/phases_*.png draws the average reward since each phase began. Finished runs are
    kept: running again resumes.
    """
    run_study("traffic", **options)


@click.command()
@SYSTEMS_OPTION
@click.option(
    "--learner",
    "learners",
    multiple=True,
    type=click.Choice(["qgreedyucb", "qlearning"]),
    help="Only these learners (repeatable) [default: both].",
)
@study_options(
    quick="10^6 steps, 5 seeds (about a minute on 2 cores) [default].",
    full="10^7 steps, 20 seeds (about 10 minutes on 2 cores).",
    out="stepsize",
)
def stepsize(**options: Any) -> None:
    """Step sizes: the paper's open question on convergence speed, measured.

    Q-greedyUCB and Q-learning with each step-size rule (the paper's 1/(k+1) at three
    scales, power (k+1)^-omega, constant and the global clock 1/(t+1), at two settings each)
    on the paper's two systems and B=50. The table (stepsize.md, .csv, .json) gives the
    coupled regret at each decade with 95% intervals, its log-log slope, the share of seeds
    whose greedy policy ends optimal for good and when, and the final greedy gap; its last
    lines answer the question per system. figures/stepsize_<system>_<learner>.png draws
    it. Finished runs are kept: running again resumes.
    """
    run_study("stepsize", **options)


@click.command()
@click.option(
    "--part",
    "parts",
    multiple=True,
    type=click.Choice(["budget", "capacity", "scaling"]),
    help="Only these parts (repeatable) [default: all three].",
)
@study_options(
    quick="budget 10^5 slots, capacity and scaling 10^4, 2-3 seeds (a few minutes) [default].",
    full="budget 10^7 slots x 10 seeds, capacity 10^6 x 10, scaling 10^6 x 2: the targets.",
    out="manyusers",
)
def manyusers(**options: Any) -> None:
    """Many users, learned: every user's learner with one shared price, against the exact answers.

    budget: 10 users under a power budget of 95% of their unconstrained power, Q-greedyUCB and
    Q-learning per user with one multiplier (pid) and certainty, against D*(E) of the exact
    decomposition; capacity: 100 users and 90% of their mean arrivals, certainty (the exact
    index of its estimate), wiql, Q-learning and Q-greedyUCB pooled over copies, against the
    index policy and the relaxation bound; scaling: N = 10, 100, 1000, pooled and not. The
    table (manyusers.md, .csv, .json) has 95% intervals over seeds and a verdict;
    figures/manyusers_<part>_N<n>.png draws the learned policy's cost and the price against
    slots. Finished runs are kept: running again resumes.
    """
    run_study("manyusers", **options)
