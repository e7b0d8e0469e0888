"""The ``qgreedyucb`` command line.

Every command prints a readable report by default and, with ``--json``, exactly one JSON
object on stdout (progress goes to stderr). Bad input is refused with one line naming the
parameter, its value and what is allowed, and exit status 2.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from collections.abc import Callable
from typing import Any

import click
import numpy as np

from . import __version__
from .system import OVERFLOW_RULES, QueueSystem


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def emit_json(obj: dict[str, Any]) -> None:
    """Print one JSON object on stdout (non-finite numbers become null)."""
    click.echo(json.dumps(_jsonable(obj), allow_nan=False))


def _parse_power(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise click.BadParameter(
            f"{text!r}: give the power cost of sending 0, 1, ..., C packets as numbers "
            "separated by commas, e.g. 0,1,4,9", param_hint="--power") from None


def system_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The options that describe a :class:`QueueSystem` (same names as its fields)."""
    options = [
        click.option("-B", "--buffer", type=int, required=True, help="Buffer size B."),
        click.option("-M", "--batch", type=int, required=True, help="Packets per arrival M."),
        click.option("-C", "--max-tx", type=int, required=True,
                     help="Most packets sent per slot C."),
        click.option("--alpha", type=float, required=True,
                     help="Arrival probability per slot, in (0, 1]."),
        click.option("--lam", type=float, default=1.0, show_default=True,
                     help="Weight of power against delay (Lagrange multiplier)."),
        click.option("--power", "power", type=str, default=None,
                     help="Power of sending 0..C packets, comma-separated [default: c**2]."),
        click.option("--overflow", type=click.Choice(OVERFLOW_RULES), default="error",
                     show_default=True, help="Rule where no action keeps 0 <= q-c <= B-M."),
        click.option("--drop-penalty", type=float, default=0.0, show_default=True,
                     help="Cost per lost packet (overflow drop or reject)."),
    ]

    @functools.wraps(func)
    def wrapper(**kwargs: Any) -> Any:
        kwargs["system"] = QueueSystem(
            buffer=kwargs.pop("buffer"), batch=kwargs.pop("batch"),
            max_tx=kwargs.pop("max_tx"), alpha=kwargs.pop("alpha"), lam=kwargs.pop("lam"),
            power=_parse_power(kwargs.pop("power")), overflow=kwargs.pop("overflow"),
            drop_penalty=kwargs.pop("drop_penalty"),
        )
        return func(**kwargs)

    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def json_option(func: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--json", "as_json", is_flag=True,
                        help="Print one JSON object on stdout.")(func)


def policy_table(policy: np.ndarray, optimal: np.ndarray | None = None) -> str:
    """A readable table: queue length, packets sent, probability (and the optimum)."""
    lines = ["  q  send  prob" + ("  optimal" if optimal is not None else "")]
    for q, row in enumerate(np.asarray(policy)):
        acts = np.flatnonzero(row > 1e-12)
        for i, a in enumerate(acts):
            head = f"{q:>3}" if i == 0 else "   "
            line = f"{head}  {a:>4}  {row[a]:.4f}"
            if optimal is not None and i == 0:
                line += f"  {int(optimal[q]):>7}"
            lines.append(line)
    return "\n".join(lines)


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="qgreedyucb")
def cli() -> None:
    """Exact and learned delay-optimal schedulers for a power-constrained queue.

    The system (Zhao, Lee, Chen): a buffer of B packets, Bernoulli(alpha) arrivals of M
    packets, a transmitter sending up to C packets a slot at power cost e(c) (default c**2).
    Reward per slot: -(q/(alpha M) + lam e(c)).
    """


@cli.command()
@system_options
@click.option("--power-budget", type=float, default=None,
              help="Solve P1: least delay with average power <= this budget.")
@click.option("--method", type=click.Choice(["pi", "rvi", "lp"]), default="pi",
              show_default=True, help="Solver for P2 (P1 always uses the LP).")
@json_option
def solve(system: QueueSystem, power_budget: float | None, method: str, as_json: bool) -> None:
    """The exact optimal scheduler (problem P2, or P1 with --power-budget)."""
    from .solve import solve as solve_mdp

    mdp = system.mdp()
    sol = solve_mdp(mdp, method=method, power_budget=power_budget)
    method_used = "lp" if power_budget is not None else method
    if as_json:
        out: dict[str, Any] = {"system": system.as_dict(), "power_budget": power_budget}
        out.update(sol.to_dict())
        out["method"] = method_used
        emit_json(out)
        return
    problem = f"P1 (least delay, power budget {power_budget:g})" if power_budget is not None \
        else f"P2 (lam = {system.lam:g})"
    click.echo(f"system {system.label()}: {problem}, method {method_used}")
    click.echo(f"gain  {sol.gain:.6f}   delay {sol.delay:.6f}   power {sol.power:.6f}"
               + (f"   drops {sol.drops:.6f}" if system.overflow != "error" else ""))
    if sol.multiplier is not None:
        click.echo(f"multiplier lambda* {sol.multiplier:.6f}")
    if not sol.converged:
        click.echo(f"warning: {sol.message}", err=True)
    click.echo(policy_table(sol.policy))


@cli.command()
@system_options
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False), default=None,
              help="Draw the delay-power plane (paper Fig. 2) to this PNG/SVG file.")
@click.option("--limit", type=int, default=200_000, show_default=True,
              help="Most threshold policies to enumerate for the points.")
@json_option
def tradeoff(system: QueueSystem, plot_file: str | None, limit: int, as_json: bool) -> None:
    """The optimal delay-power trade-off curve and every threshold policy's point."""
    from .solve import threshold_policies, tradeoff_curve

    mdp = system.mdp()
    vertices = tradeoff_curve(mdp)
    points = threshold_policies(mdp, limit=limit)
    if plot_file:
        from .plots import save, tradeoff_plot

        save(tradeoff_plot(vertices, points, system=system), plot_file)
    if as_json:
        emit_json({
            "system": system.as_dict(),
            "vertices": [v.to_dict() for v in vertices],
            "points": [{"power": p.power, "delay": p.delay, "policy": list(p.policy)}
                       for p in points],
            "plot": plot_file,
        })
        return
    click.echo(f"system {system.label()}: {len(vertices)} vertices on the optimal curve, "
               f"{len(points)} threshold policies")
    click.echo("   power      delay   lam range            policy")
    for v in vertices:
        hi = "inf" if math.isinf(v.lam_max) else f"{v.lam_max:.4f}"
        click.echo(f"{v.power:8.4f}  {v.delay:9.4f}   [{v.lam_min:.4f}, {hi:>7}]   "
                   + ",".join(str(a) for a in v.policy))
    if plot_file:
        click.echo(f"plot written to {plot_file}")


def _parse_count(name: str, text: str) -> int:
    """An integer that may be written 1e7 or 10_000_000."""
    try:
        value = float(text.replace("_", ""))
    except ValueError:
        raise ValueError(f"{name}={text!r}: must be a whole number >= 1 (1e7 is fine)") from None
    if not value.is_integer() or value < 1:
        raise ValueError(f"{name}={text!r}: must be a whole number >= 1 (1e7 is fine)")
    return int(value)


class _Progress:
    """A tqdm bar on stderr over a known number of steps."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="step", unit_scale=True, file=sys.stderr,
                        disable=not enabled, dynamic_ncols=True)

    def __call__(self, n: int) -> None:
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()


@cli.command()
@system_options
@click.option("--algo", "algorithm", default="qgreedyucb", show_default=True,
              help="Learner: qgreedyucb, qlearning, arl, rlearning, differential.")
@click.option("--steps", default="1e6", show_default=True, help="Steps per run (1e7 is fine).")
@click.option("--seeds", default=1, show_default=True, type=int, help="Number of seeds.")
@click.option("--seed", "seed0", default=0, show_default=True, type=int, help="First seed.")
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--checkpoints-per-decade", default=20, show_default=True, type=int)
@click.option("--sigma", type=float, help="qgreedyucb: bonus weight.")
@click.option("--delta", type=float, help="qgreedyucb: confidence parameter.")
@click.option("--epsilon", type=float, help="Exploration probability (qgreedyucb: epsilon-mix).")
@click.option("--phi", type=float, help="Step size phi/(k+theta): phi.")
@click.option("--theta", type=float, help="Step size phi/(k+theta): theta.")
@click.option("--reference", type=int, help="qgreedyucb, qlearning: reference state.")
@click.option("--ties", type=str, help="Tie-breaking: random or lowest.")
@click.option("--target", type=str, help="qgreedyucb: next-state value from q or qhat.")
@click.option("--beta", type=float, help="arl, rlearning: reward-rate step size.")
@click.option("--eta", type=float, help="differential: reward-rate step ratio.")
@click.option("--ref-state", type=int, help="arl: state of the pinned pair.")
@click.option("--ref-action", type=int, help="arl: action of the pinned pair.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def learn(system: QueueSystem, algorithm: str, steps: str, seeds: int, seed0: int,
          workers: int | None, checkpoints_per_decade: int, no_progress: bool, as_json: bool,
          **setting_values: Any) -> None:
    """Run a learner over several seeds and compare it with the exact optimum."""
    from .learn import make_settings, run_seeds

    n_steps = _parse_count("steps", steps)
    if seeds < 1:
        raise ValueError(f"seeds={seeds!r}: must be an integer >= 1")
    if seed0 < 0:
        raise ValueError(f"seed={seed0!r}: must be an integer >= 0")
    given = {k: v for k, v in setting_values.items() if v is not None}
    settings = make_settings(algorithm, **given)
    mdp = system.mdp()
    bar = _Progress(n_steps * seeds, algorithm, enabled=not no_progress)
    traces = run_seeds(mdp, algorithm, settings, steps=n_steps,
                       seeds=range(seed0, seed0 + seeds), workers=workers,
                       checkpoints_per_decade=checkpoints_per_decade, progress=bar)
    bar.close()
    first = traces[0]
    if as_json:
        emit_json({
            "algorithm": algorithm, "settings": settings.as_dict(), "system": system.as_dict(),
            "steps": n_steps, "optimal_gain": first.optimal_gain,
            "optimal_policy": first.optimal_policy.tolist(),
            "runs": [t.summary() for t in traces],
        })
        return
    g = first.optimal_gain
    click.echo(f"{algorithm} on {system.label()}: {n_steps:,} steps x {seeds} seeds; "
               f"optimal gain {g:.6f}")
    click.echo(" seed  avg reward     regret   greedy gain  converged at  steps/s")
    for t in traces:
        conv = "-" if t.converged_at is None else f"{t.converged_at:,}"
        click.echo(f"{t.seed:>5}  {t.final_average_reward:10.5f}  {t.final_regret:9.4g}  "
                   f"{t.greedy_gain[-1]:12.6f}  {conv:>12}  {t.steps_per_second:8.3g}")
    optimal = sum(t.converged_at is not None for t in traces)
    click.echo(f"final greedy policy optimal in {optimal}/{seeds} seeds; mean regret "
               f"{np.mean([t.final_regret for t in traces]):.6g}")
    click.echo("  q  optimal  learned (one column per seed)")
    for q in range(mdp.n_states):
        learned = " ".join(str(int(t.greedy[-1][q])) for t in traces)
        click.echo(f"{q:>3}  {int(first.optimal_policy[q]):>7}  {learned}")


@cli.command()
@click.option("--steps", default="1e7", show_default=True, help="Compiled steps per run.")
@click.option("--python-steps", default="2e4", show_default=True,
              help="Steps of the plain-Python loop.")
@click.option("--repeats", default=3, show_default=True, type=int)
@json_option
def bench(steps: str, python_steps: str, repeats: int, as_json: bool) -> None:
    """Steps per second of every learner, compiled and as plain Python (same run)."""
    from .learn.bench import bench as run_bench

    if repeats < 1:
        raise ValueError(f"repeats={repeats!r}: must be an integer >= 1")
    result = run_bench(_parse_count("steps", steps), _parse_count("python_steps", python_steps),
                       repeats, progress=lambda name: click.echo(f"  measured {name}", err=True))
    if as_json:
        emit_json(result)
        return
    click.echo("B=12, M=5, C=5, alpha=0.4, lam=1; one core; median of "
               f"{repeats} runs")
    click.echo("| learner | compiled (M steps/s) | plain Python (k steps/s) | speed-up |")
    click.echo("|---|---|---|---|")
    for row in result["algorithms"]:
        click.echo(f"| {row['algorithm']} | {row['steps_per_second'] / 1e6:.1f} | "
                   f"{row['python_steps_per_second'] / 1e3:.1f} | {row['speedup']:.0f}x |")
    par = result["parallel"]
    click.echo(f"qgreedyucb, 2 seeds: {par['workers_1'] / 1e6:.1f} M steps/s on 1 worker, "
               f"{par['workers_2'] / 1e6:.1f} M on 2 ({par['speedup']:.2f}x)")


def _summary_table(summary: Any) -> str:
    """Readable per-group table from :func:`summarize` output."""
    lines = [f"{'system':<24} {'algorithm':<24} {'seeds':>5}  {'final avg reward [95% CI]':<32}"
             f" {'policy regret':>13} {'optimal':>8}"]
    for (system, algorithm, _), g in summary.groupby(["system", "variant", "settings"],
                                                      sort=False):
        m = g.set_index("metric")
        far = m.loc["final_average_reward"]
        pr = m.loc["policy_regret"]
        fo = m.loc["fraction_optimal"]
        lines.append(f"{system:<24} {algorithm:<24} {int(far['n']):>5}  "
                     f"{far['mean']:9.4f} [{far['low']:.4f}, {far['high']:.4f}]".ljust(78)
                     + f" {pr['mean']:13.3g} {fo['mean']:8.0%}")
    return "\n".join(lines)


@cli.command("run")
@click.argument("experiment_file", type=click.Path(dir_okay=False))
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local",
              show_default=True, help="Local processes, or Ray (pip install 'qgreedyucb[ray]').")
@click.option("--address", default=None, help="Ray cluster address to join.")
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--out", default="results", show_default=True, type=click.Path(file_okay=False),
              help="Results folder (one folder per run inside).")
@click.option("--force", is_flag=True, help="Recompute runs that are already complete.")
@click.option("--no-plots", is_flag=True, help="Skip the figures.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def run_cmd(experiment_file: str, backend: str, address: str | None, workers: int | None,
            out: str, force: bool, no_plots: bool, no_progress: bool, as_json: bool) -> None:
    """Run an experiment file; complete runs are skipped, killed ones resume."""
    from .experiments import load_experiment, load_results, plot_results, run_experiment
    from .experiments.run import write_tables

    experiment = load_experiment(experiment_file)
    report = run_experiment(experiment, out, backend=backend, workers=workers,
                            address=address, force=force, progress=not no_progress)
    runs, checkpoints = load_results(out)
    summary, _ = write_tables(out, runs, checkpoints)
    figures = [] if no_plots else plot_results(out, runs=runs, checkpoints=checkpoints)
    if as_json:
        emit_json({**report.to_dict(), "experiment": experiment.name,
                   "runs": len(experiment.runs),
                   "figures": [str(p) for p in figures]})
        return
    click.echo(f"{experiment.name}: {len(experiment.runs)} runs; computed "
               f"{len(report.computed)}, already complete {len(report.skipped)}, "
               f"corrupt and redone {len(report.corrupt)}; results in {out}")
    click.echo(_summary_table(summary))
    if figures:
        click.echo(f"{len(figures)} figure files in {figures[0].parent}")


@cli.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@json_option
def results(results_dir: str, as_json: bool) -> None:
    """What a results folder holds: runs, statistics, and any corrupt folders."""
    import warnings

    from .experiments import ResultStore, load_results, paired_regret, summarize

    _, problems = ResultStore(results_dir).scan()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs, checkpoints = load_results(results_dir)
    if runs.empty:
        summary = paired = None
    else:
        summary, paired = summarize(runs, checkpoints), paired_regret(runs, checkpoints)
    if as_json:
        emit_json({
            "runs": [] if runs.empty else runs.to_dict("records"),
            "summary": [] if summary is None else summary.to_dict("records"),
            "paired_regret": [] if paired is None else paired.to_dict("records"),
            "problems": [{"id": p.run_id, "reason": p.reason} for p in problems],
        })
        return
    click.echo(f"{results_dir}: {len(runs)} complete runs, {len(problems)} unusable folders")
    for p in problems:
        click.echo(f"  unusable {p.run_id}: {p.reason}")
    if summary is not None:
        click.echo(_summary_table(summary))
        if paired is not None and not paired.empty:
            click.echo("regret reduction of qgreedyucb, 1 - R_qgreedyucb / R_baseline "
                       "[95% CI]:")
            for _, row in paired.iterrows():
                click.echo(f"  {row['system']:<24} vs {row['baseline']:<24} t={row['t']:<9.0e}"
                           f" {row['reduction']:+7.1%} [{row['reduction_low']:+.1%}, "
                           f"{row['reduction_high']:+.1%}]")


@cli.command()
@click.argument("results_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--out", default=None, type=click.Path(file_okay=False),
              help="Folder for the figures [default: RESULTS_DIR/figures].")
@json_option
def plot(results_dir: str, out: str | None, as_json: bool) -> None:
    """Draw every figure of a results folder (PNG and SVG)."""
    from .experiments import plot_results

    files = plot_results(results_dir, out)
    if as_json:
        emit_json({"figures": [str(p) for p in files]})
        return
    for f in files:
        click.echo(str(f))


@cli.command()
@click.option("--quick", "mode", flag_value="quick", default=True,
              help="10^7 steps, 5 seeds (about a minute on 2 cores) [default].")
@click.option("--full", "mode", flag_value="full", help="10^7 steps, 20 seeds, as the paper.")
@click.option("--out", default="reproduction", show_default=True,
              type=click.Path(file_okay=False), help="Folder for results, figures, report.")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local",
              show_default=True)
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--steps", default=None, help="Override the steps of every run (e.g. 1e5).")
@click.option("--seeds", default=None, type=int, help="Override the number of seeds.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@json_option
def reproduce(mode: str, out: str, backend: str, workers: int | None, steps: str | None,
              seeds: int | None, no_progress: bool, as_json: bool) -> None:
    """Run the paper's Section 5 and write a report of where its claims hold."""
    from .report import claims_rows
    from .report import reproduce as run_reproduction

    if seeds is not None and seeds < 1:
        raise ValueError(f"seeds={seeds!r}: must be an integer >= 1")
    rep = run_reproduction(out, mode=mode, backend=backend, workers=workers,
                           steps=None if steps is None else _parse_count("steps", steps),
                           seeds=seeds, progress=not no_progress)
    if as_json:
        emit_json({"report": str(rep.report_md), "html": str(rep.report_html),
                   "seconds": rep.seconds, "claims": [c.__dict__ for c in rep.claims],
                   "figures": {k: str(v) for k, v in rep.figures.items()}})
        return
    for row in claims_rows(rep.claims):
        click.echo(f"- {row[0]}\n    paper: {row[1]}\n    here:  {row[2]}\n    {row[3]}")
    click.echo(f"report: {rep.report_md} and {rep.report_html} ({rep.seconds:.0f} s)")


def main(argv: list[str] | None = None) -> int:
    """Entry point: one-line errors with exit status 2 instead of tracebacks."""
    try:
        cli.main(args=argv, prog_name="qgreedyucb", standalone_mode=False)
    except click.exceptions.NoArgsIsHelpError as exc:
        click.echo(exc.ctx.get_help() if exc.ctx else str(exc))
        return 0
    except click.UsageError as exc:
        hint = f" (see 'qgreedyucb {exc.ctx.info_name} --help')" if exc.ctx else ""
        click.echo(f"error: {exc.format_message()}{hint}".replace("\n", " "), err=True)
        return 2
    except ValueError as exc:
        if os.environ.get("QGREEDYUCB_DEBUG"):
            raise
        click.echo(f"error: {exc}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    return 0


if __name__ == "__main__":
    sys.exit(main())
