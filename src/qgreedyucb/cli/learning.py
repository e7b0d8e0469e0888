"""The learners: ``learn`` and ``bench``."""

from __future__ import annotations

from typing import Any

import click

from ..errors import QGreedyUCBError
from ..learn import ALGORITHMS
from ..learn.adapt import AdaptSettings
from ..learn.constrained import BudgetSettings
from ..system import QueueSystem
from .options import (
    WHOLE,
    Progress,
    algorithm_option,
    check_range,
    json_option,
    parse_count,
    settings_options,
    system_options,
)
from .render import (
    budget_report,
    emit_json,
    learn_json,
    learn_report,
    phase_budget_report,
    phase_report,
)

POWER_BUDGET_HELP = (
    "Learn problem P1: least delay with average power <= this budget "
    "(the learner's constrained form; lam is then learned)."
)


@click.command()
@system_options(schedule=True)
@algorithm_option("Learner.")
@click.option(
    "--steps",
    default=None,
    help="Steps per run (1e7 is fine) [default: 1e6, or the --alpha-schedule's].",
)
@click.option("--seeds", default=1, show_default=True, type=WHOLE, help="Number of seeds.")
@click.option("--seed", "seed0", default=0, show_default=True, type=WHOLE, help="First seed.")
@click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores].")
@click.option("--checkpoints-per-decade", default=20, show_default=True, type=WHOLE)
@settings_options([(a.name, a.settings) for a in ALGORITHMS.values()], owners=True)
@settings_options([("", BudgetSettings)], helps={"power_budget": POWER_BUDGET_HELP})
@settings_options([("", AdaptSettings)])
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def learn(
    system: QueueSystem,
    algorithm: str,
    steps: str | None,
    seeds: int,
    seed0: int,
    workers: int | None,
    checkpoints_per_decade: int,
    no_progress: bool,
    as_json: bool,
    setting_values: dict[str, Any],
    phases: list[tuple[Any, ...]] | None,
) -> None:
    """Run a learner over several seeds and compare it with the exact optimum.

    Learner settings (the options below --checkpoints-per-decade) belong to the learners
    named in their help; giving one the chosen learner does not have is refused.

    With --power-budget E the learner runs in its constrained form (problem P1: least
    delay with average power <= E, the multiplier learned by --multiplier-rule) and is
    measured against the exact P1 optimum D*(E), lambda* (the linear program).

    With --alpha-schedule the traffic changes by phase; each run reports, per phase, its
    optimum, recovered_after (steps until the greedy policy is the phase's optimum for
    good) and the coupled regret against the phase-wise optimum. --adapt window|restart
    runs the learner's adaptive form.
    """
    from ..learn import run_seeds

    n_steps, staged = _learn_size(system, steps, phases, seeds, seed0, checkpoints_per_decade)
    config = _learner(algorithm, setting_values, phases)
    mdp = system.mdp() if staged is None else staged[0].mdp
    bar = Progress(n_steps * seeds, algorithm, enabled=not no_progress)
    try:
        traces = run_seeds(
            mdp,
            algorithm,
            config.settings,
            steps=n_steps,
            seeds=range(seed0, seed0 + seeds),
            workers=workers,
            checkpoints_per_decade=checkpoints_per_decade,
            progress=bar,
            budget=config.budget,
            adapt=config.adapt,
            phases=staged,
        )
    finally:
        bar.close()
    if as_json:
        emit_json(learn_json(config, system, n_steps, traces, phases))
    elif traces[0].budget is not None and traces[0].phases is not None:
        phase_budget_report(algorithm, system, n_steps, traces, phases)
    elif traces[0].budget is not None:
        budget_report(algorithm, system, n_steps, traces)
    elif traces[0].phases is not None:
        phase_report(algorithm, system, n_steps, traces, config.adapt)
    else:
        learn_report(algorithm, system, mdp, n_steps, traces)


def _learner(algorithm: str, values: dict[str, Any], phases: Any) -> Any:
    """The learner's configuration (phases with their own power budgets make it a
    constrained run)."""
    from ..learn.config import LearnerConfig
    from ..learn.phases import has_budgets

    if has_budgets(phases):
        if "power_budget" in values:
            raise QGreedyUCBError(
                f"--power-budget={values['power_budget']:g}: has no effect, the "
                "--alpha-schedule's phases carry their own budgets (alpha:steps:budget); "
                "drop --power-budget or the phases' budgets"
            )
        values = {**values, "power_budget": phases[0][2]}
    return LearnerConfig.from_flat(algorithm, values)


def _learn_size(
    system: QueueSystem,
    steps: str | None,
    phases: list[tuple[Any, ...]] | None,
    seeds: int,
    seed0: int,
    per_decade: int,
) -> tuple[int, Any]:
    """``learn``'s steps (parsed; by default 1e6 or the schedule's) and phases, with the
    seeds and checkpoints checked."""
    from ..learn.phases import build_phases, check_steps, schedule_steps
    from ..learn.runner import MAX_CHECKPOINTS_PER_DECADE, MAX_SEEDS, MAX_STEPS

    if steps is None and phases is not None and schedule_steps(phases) > MAX_STEPS:
        raise QGreedyUCBError(
            f"--alpha-schedule: its phases sum to {schedule_steps(phases):.3g} steps; "
            f"allowed: at most {MAX_STEPS:.0e} in all"
        )
    if steps is None:
        steps = "1e6" if phases is None else str(schedule_steps(phases))
    n_steps = parse_count("steps", steps, MAX_STEPS)
    staged = None
    if phases is not None:
        check_steps(n_steps, phases)
        staged = build_phases(system, phases)
    check_range("seeds", seeds, 1, MAX_SEEDS)
    check_range("seed", seed0, 0, 2**63 - 1 - seeds)
    check_range("checkpoints_per_decade", per_decade, 1, MAX_CHECKPOINTS_PER_DECADE)
    return n_steps, staged


@click.command()
@click.option("--steps", default="1e7", show_default=True, help="Compiled steps per run.")
@click.option(
    "--python-steps", default="2e4", show_default=True, help="Steps of the plain-Python loop."
)
@click.option("--repeats", default=3, show_default=True, type=click.IntRange(1, 100))
@json_option
def bench(steps: str, python_steps: str, repeats: int, as_json: bool) -> None:
    """Steps per second of every learner, compiled and as plain Python (same run)."""
    from ..bench import bench as run_bench

    result = run_bench(
        parse_count("steps", steps, 10**10),
        parse_count("python_steps", python_steps, 10**8),
        repeats,
        progress=lambda name: click.echo(f"  measured {name}", err=True),
    )
    if as_json:
        emit_json(result)
        return
    click.echo(
        "B=12, M=5, C=5, alpha=0.4, lam=1; one core; median of "
        f"{repeats} runs; 'under E=6': the constrained form, power budget 6, "
        "multiplier rule pid (certainty: its LP re-plans included)"
    )
    click.echo("| learner | compiled (M steps/s) | plain Python (k steps/s) | speed-up |")
    click.echo("|---|---|---|---|")
    for row in result["algorithms"]:
        click.echo(
            f"| {row['algorithm']} | {row['steps_per_second'] / 1e6:.1f} | "
            f"{row['python_steps_per_second'] / 1e3:.1f} | {row['speedup']:.0f}x |"
        )
    for row in result["users"]:
        pooled = ", pooled" if row["pool"] else ""
        click.echo(
            f"| {row['algorithm']}, {row['n_users']} users{pooled} (M user-slots/s) | "
            f"{row['user_slots_per_second'] / 1e6:.1f} | "
            f"{row['python_user_slots_per_second'] / 1e3:.1f} | {row['speedup']:.0f}x |"
        )
    par = result["parallel"]
    click.echo(
        f"qgreedyucb, 2 seeds: {par['workers_1'] / 1e6:.1f} M steps/s on 1 worker, "
        f"{par['workers_2'] / 1e6:.1f} M on 2 ({par['speedup']:.2f}x)"
    )
