"""Experiment files and results folders: ``run``, ``results`` and ``plot``."""

from __future__ import annotations

import os
from typing import Any

import click

from ..errors import QGreedyUCBError
from ..experiments.backends import BACKENDS
from .options import WHOLE, json_option
from .render import emit_json, summary_table


@click.command("run")
@click.argument("experiment_file", type=click.Path(dir_okay=False))
@click.option(
    "--backend",
    type=click.Choice(BACKENDS),
    default="local",
    show_default=True,
    help="Local processes, or Ray (pip install 'qgreedyucb[ray]').",
)
@click.option("--address", default=None, help="Ray cluster address to join.")
@click.option("--workers", default=None, type=WHOLE, help="Processes [default: all cores].")
@click.option(
    "--out",
    default="results",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Results folder (one folder per run inside).",
)
@click.option(
    "--force",
    is_flag=True,
    help="Recompute runs that are already complete, and "
    "write into a folder the toolkit did not create.",
)
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def run_cmd(
    experiment_file: str,
    backend: str,
    address: str | None,
    workers: int | None,
    out: str,
    force: bool,
    no_plots: bool,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Run an experiment file; complete runs are skipped, killed ones resume.

    A file of learners ([system], [[algorithms]], [run]) or of many users ([[users]],
    [shared], [run]: see the many-users guide).
    """
    from ..experiments import load_results, parse_experiment, plot_results, run_experiment
    from ..experiments.execute import write_tables
    from ..experiments.spec import read_experiment_file
    from ..experiments.store import claim_output
    from ..users.sweep import is_users_file

    data = read_experiment_file(experiment_file)
    if is_users_file(data):
        _run_users(data, experiment_file, backend, address, workers, out, force, no_plots,
                   no_progress, as_json)  # fmt: skip
        return
    experiment = parse_experiment(data, experiment_file)
    with claim_output(out, force=force):
        report = run_experiment(
            experiment,
            out,
            backend=backend,
            workers=workers,
            address=address,
            force=force,
            progress=not no_progress,
        )
        runs, checkpoints = load_results(out, ids=[r.id for r in experiment.runs])
        summary, _ = write_tables(out, runs, checkpoints)
        figures = [] if no_plots else plot_results(out, runs=runs, checkpoints=checkpoints)
    _report_run(experiment, report, summary, figures, out, as_json)


def _report_run(
    experiment: Any, report: Any, summary: Any, figures: list[Any], out: str, as_json: bool
) -> None:
    """What ``run`` prints of a file of learners."""
    if as_json:
        emit_json(
            {
                **report.to_dict(),
                "experiment": experiment.name,
                "runs": len(experiment.runs),
                "figures": [str(p) for p in figures],
            }
        )
        return
    twice = experiment.duplicates
    click.echo(
        f"{experiment.name}: {len(experiment.runs)} runs; computed "
        f"{len(report.computed)}, already complete {len(report.skipped)}, "
        f"corrupt and redone {len(report.corrupt)}"
        + (f", asked for twice and computed once {twice}" if twice else "")
        + f"; results in {out}"
    )
    click.echo(summary_table(summary))
    if figures:
        click.echo(f"{len(figures)} figure files in {figures[0].parent}")


def _run_users(
    data: dict[str, object],
    source: str,
    backend: str,
    address: str | None,
    workers: int | None,
    out: str,
    force: bool,
    no_plots: bool,
    no_progress: bool,
    as_json: bool,
) -> None:
    """``run`` of a file of many users: its runs, its table and its figures."""
    from ..experiments.store import claim_output
    from ..users.sweep import (
        parse_users_experiment,
        run_users_experiment,
        table_markdown,
        users_figures,
        write_users_tables,
    )

    experiment = parse_users_experiment(data, source)
    with claim_output(out, force=force, kind="users") as root:
        report = run_users_experiment(
            experiment,
            root,
            backend=backend,
            workers=workers,
            address=address,
            force=force,
            progress=not no_progress,
        )
        tables = write_users_tables(root, report["rows"])
        figures = [] if no_plots else users_figures(root, experiment, report["rows"])
    if as_json:
        emit_json(
            {
                "experiment": experiment.name,
                "runs": len(experiment.runs),
                **report,
                "tables": [str(p) for p in tables],
                "figures": [str(p) for p in figures],
            }
        )
        return
    click.echo(
        f"{experiment.name}: {len(experiment.runs)} runs of many users; computed "
        f"{report['computed']}, already complete {report['skipped']}; results in {root}"
    )
    click.echo(table_markdown(report["rows"]), nl=False)
    if figures:
        click.echo(f"{len(figures)} figure files in {figures[0].parent}")


@click.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@json_option
def results(results_dir: str, as_json: bool) -> None:
    """What a results folder holds: runs, statistics, and any corrupt folders."""
    from ..experiments import ResultStore, load_results, paired_regret, summarize
    from ..users.sweep import is_users_folder, load_users_folder, table_markdown

    if is_users_folder(results_dir):
        experiment, rows, broken = load_users_folder(results_dir)
        if as_json:
            emit_json({"runs": len(experiment.runs), "unreadable": broken, "rows": rows})
            return
        click.echo(
            f"{results_dir}: {len(experiment.runs)} complete runs of many users, "
            f"{broken} unreadable files"
        )
        click.echo(table_markdown(rows), nl=False)
        return
    _, problems = ResultStore(results_dir).scan()
    runs, checkpoints = load_results(results_dir, warn=False)
    if runs.empty:
        summary = paired = None
    else:
        summary, paired = summarize(runs, checkpoints), paired_regret(runs, checkpoints)
    if as_json:
        emit_json(
            {
                "runs": [] if runs.empty else runs.to_dict("records"),
                "summary": [] if summary is None else summary.to_dict("records"),
                "paired_regret": [] if paired is None else paired.to_dict("records"),
                "problems": [{"id": p.run_id, "reason": p.reason} for p in problems],
            }
        )
        return
    click.echo(f"{results_dir}: {len(runs)} complete runs, {len(problems)} unusable folders")
    for p in problems:
        click.echo(f"  unusable {p.run_id}: {p.reason}")
    if summary is not None:
        click.echo(summary_table(summary))
        if paired is not None and not paired.empty:
            click.echo(
                "regret reduction of qgreedyucb, 1 - R_qgreedyucb / R_baseline "
                "[95% CI] (regret: t g* - sum r; coupled: against the optimal policy "
                "on the same arrivals):"
            )
            for _, row in paired.iterrows():
                measure = "coupled" if row["measure"] == "coupled_regret" else "regret"
                click.echo(
                    f"  {row['system']:<24} vs {row['baseline']:<24} {measure:<7} "
                    f"t={row['t']:<9.0e} {row['reduction']:+7.1%} "
                    f"[{row['reduction_low']:+.1%}, {row['reduction_high']:+.1%}]"
                )


@click.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@click.option(
    "--out",
    default=None,
    type=click.Path(file_okay=False),
    help="Folder for the figures [default: RESULTS_DIR/figures].",
)
@click.option("--force", is_flag=True, help="Write into a folder the toolkit did not create.")
@json_option
def plot(results_dir: str, out: str | None, force: bool, as_json: bool) -> None:
    """Draw every figure of a results folder (PNG and SVG).

    The figures go into RESULTS_DIR/figures, or into --out: a folder that is new, empty or
    made by the toolkit (as for run and reproduce; --force writes into another)."""
    from ..experiments import load_results, plot_results
    from ..experiments.store import claim_output
    from ..io import check_writable
    from ..users.sweep import is_users_folder

    if is_users_folder(results_dir):
        _plot_users(results_dir, out, force, as_json)
        return
    runs, checkpoints = load_results(results_dir)
    if runs.empty:
        raise QGreedyUCBError(f"{results_dir}: no complete runs, nothing to plot")
    if out is None:
        check_writable(os.path.join(results_dir, "figures"))
        files = plot_results(results_dir, None, runs=runs, checkpoints=checkpoints)
    else:
        with claim_output(out, force=force, kind="figures"):
            files = plot_results(results_dir, out, runs=runs, checkpoints=checkpoints)
    if as_json:
        emit_json({"figures": [str(p) for p in files]})
        return
    for f in files:
        click.echo(str(f))


def _plot_users(results_dir: str, out: str | None, force: bool, as_json: bool) -> None:
    """``plot`` of a folder of many users: its figures again, into it or into ``out``."""
    from ..experiments.store import claim_output
    from ..users.sweep import load_users_folder, users_figures

    experiment, rows, _ = load_users_folder(results_dir)
    if not rows:
        raise QGreedyUCBError(f"{results_dir}: no complete runs, nothing to plot")
    with claim_output(out or results_dir, force=force, kind="users") as root:
        figures = users_figures(root, experiment, rows)
    if as_json:
        emit_json({"figures": [str(p) for p in figures]})
        return
    click.echo(f"{len(figures)} figure files in {root}")
