"""What the commands print: JSON on stdout, tables and reports for people."""

from __future__ import annotations

import json
import math
from typing import Any

import click
import numpy as np

from ..io import jsonable
from ..system import QueueSystem


def emit_json(obj: dict[str, Any]) -> None:
    """Print one JSON object on stdout (non-finite numbers become null)."""
    click.echo(json.dumps(jsonable(obj), allow_nan=False))


def policy_table(
    policy: np.ndarray, optimal: np.ndarray | None = None, system: QueueSystem | None = None
) -> str:
    """A readable table: queue length, packets sent, probability (and the optimum). For a
    general ``system`` (a channel or arrival states) a deterministic policy is a grid: one
    row per queue length, one column per (channel state h, arrival state z)."""
    policy = np.asarray(policy)
    if system is not None and system.n_contexts > 1:
        G = system.n_contexts
        cols = [
            f"h{h}z{z}" if system.n_arrival_states > 1 else f"h{h}"
            for h in range(system.n_channel)
            for z in range(system.n_arrival_states)
        ]
        if np.all((policy > 1e-12).sum(axis=1) == 1):
            acts = policy.argmax(axis=1).reshape(-1, G)
            lines = ["  q  " + " ".join(f"{c:>6}" for c in cols)]
            lines += [f"{q:>3}  " + " ".join(f"{a:>6}" for a in row) for q, row in enumerate(acts)]
            return "\n".join(lines)
        lines = ["  q   h   z  send  prob"]
        for s, row in enumerate(policy):
            q, h, z = (int(x) for x in system.state_parts(s))
            for i, a in enumerate(np.flatnonzero(row > 1e-12)):
                head = f"{q:>3} {h:>3} {z:>3}" if i == 0 else " " * 11
                lines.append(f"{head}  {a:>4}  {row[a]:.4f}")
        return "\n".join(lines)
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


def summary_table(summary: Any) -> str:
    """Readable per-group table from :func:`summarize` output."""
    lines = [
        f"{'system':<24} {'learner':<24} {'steps':>8} {'seeds':>5}  "
        f"{'final avg reward [95% CI]':<32} {'policy regret':>13} {'optimal':>8}"
    ]
    for _, g in summary.groupby("group", sort=False):
        m = g.set_index("metric")
        far = m.loc["final_average_reward"]
        pr = m.loc["policy_regret"]
        fo = m.loc["fraction_optimal"]
        lines.append(
            f"{far['system']:<24} {far['variant']:<24} {int(far['t']):>8.0e} "
            f"{int(far['n']):>5}  "
            + interval(far["mean"], far["low"], far["high"]).ljust(32)
            + f" {pr['mean']:13.3g} {fo['mean']:8.0%}"
        )
    return "\n".join(lines)


def interval(mean: float, low: float, high: float) -> str:
    """A mean with its interval, ``mean [low, high]`` (the mean alone when there is no interval)."""
    if not (math.isfinite(low) and math.isfinite(high)) or low == high:
        return f"{mean:9.4f}"
    return f"{mean:9.4f} [{low:.4f}, {high:.4f}]"


def phase_report(
    algorithm: str, system: QueueSystem, steps: int, traces: list[Any], adapt: Any
) -> None:
    """The text of ``learn --alpha-schedule``: per phase and seed, when the learner recovered
    and what the phase cost it."""
    from ..learn.phases import schedule_text

    phases = traces[0].phases
    label = algorithm if adapt is None else f"{algorithm} (adapt={adapt.adapt})"
    click.echo(
        f"{label} on {system.label()} with alpha schedule "
        f"{schedule_text([(p['alpha'], p['steps']) for p in phases])}: {steps:,} "
        f"steps x {len(traces)} seeds"
    )
    click.echo("phase  alpha  optimal gain  recovered after (per seed)  coupled regret (mean)")
    for i, p in enumerate(phases):
        rec = " ".join(
            "-"
            if t.phases[i]["recovered_after"] is None
            else f"{t.phases[i]['recovered_after']:.3g}"
            for t in traces
        )
        mean = np.mean([t.phases[i]["coupled_regret"] for t in traces])
        click.echo(f"{i + 1:>5}  {p['alpha']:5g}  {p['optimal_gain']:12.6f}  {rec:<26}  {mean:.4g}")
    click.echo(
        "total coupled regret (against the phase-wise optimum) per seed: "
        + ", ".join(f"{t.final_coupled_regret:.4g}" for t in traces)
        + "; '-': never back on the phase's optimum for good"
    )


def budget_report(algorithm: str, system: QueueSystem, steps: int, traces: list[Any]) -> None:
    """The text of ``learn --power-budget``: the target and, per seed, where the run is."""
    b = traces[0].budget
    rule = b["multiplier_rule"] if algorithm != "certainty" else "the P1 linear program"
    click.echo(
        f"{algorithm} under power budget E={b['power_budget']:g} on "
        f"{system.label(b['power_budget'])}: {steps:,} steps x {len(traces)} seeds; "
        f"lambda by {rule}"
    )
    click.echo(
        f"optimum (LP): delay D*(E) = {b['optimal_delay']:.6f}, power "
        f"{b['optimal_power']:.6f}, lambda* = {b['optimal_multiplier']:.6f}"
        + ("; the budget is slack (sending as fast as allowed meets it)" if b["slack"] else "")
    )
    click.echo(
        " seed     delay     power  delay excess  power excess  lambda_t  "
        "policy delay  policy power  steps/s"
    )
    for t in traces:
        click.echo(
            f"{t.seed:>5}  {t.delay[-1]:8.5f}  {t.power[-1]:8.5f}  "
            f"{t.delay_excess[-1]:+12.4%}  {t.power_excess[-1]:+12.4%}  "
            f"{t.multiplier[-1]:8.4f}  {t.policy_delay[-1]:12.5f}  "
            f"{t.policy_power[-1]:12.5f}  {t.steps_per_second:7.3g}"
        )
    de = np.array([t.delay_excess[-1] for t in traces])
    pe = np.array([t.power_excess[-1] for t in traces])
    click.echo(
        f"mean delay excess {de.mean():+.4%} (largest {de.max():+.4%}); mean power "
        f"excess {pe.mean():+.4%} (largest |.| {np.abs(pe).max():.4%}); "
        "excess = average / optimum - 1"
    )


def phase_budget_report(
    algorithm: str, system: QueueSystem, steps: int, traces: list[Any], schedule: Any
) -> None:
    """The text of ``learn --alpha-schedule`` under a power budget: each phase's target, then
    per phase and seed where the run ended it, against that phase's own target."""
    from ..learn.phases import schedule_label, schedule_text

    first = traces[0]
    rule = first.budget["multiplier_rule"] if algorithm != "certainty" else "the P1 linear program"
    E = None if schedule is None or len(schedule[0]) > 2 else first.phases[0]["power_budget"]
    click.echo(
        f"{algorithm} on {schedule_label(system, schedule, E)} (schedule "
        f"{schedule_text(schedule)}): {steps:,} steps x {len(traces)} seeds; lambda by {rule}"
    )
    click.echo("phase  alpha  budget E   delay D*(E)  lambda*    (each phase's P1 optimum, LP)")
    for i, p in enumerate(first.phases):
        click.echo(
            f"{i + 1:>5}  {p['alpha']:5g}  {p['power_budget']:8g}  {p['optimal_delay']:12.6f}  "
            f"{p['optimal_multiplier']:8.6f}" + ("  slack" if p["slack"] else "")
        )
    click.echo(
        "phase  seed     delay     power  delay excess  power excess  lambda_t  recovered after"
    )
    for i in range(len(first.phases)):
        for t in traces:
            p = t.phases[i]
            rec = "-" if p["recovered_after"] is None else f"{p['recovered_after']:.3g}"
            click.echo(
                f"{i + 1:>5}  {t.seed:>4}  {p['delay']:8.5f}  {p['power']:8.5f}  "
                f"{p['delay_excess']:+12.4%}  {p['power_excess']:+12.4%}  "
                f"{p['multiplier']:8.4f}  {rec}"
            )
    click.echo(
        "delay and power since the phase began; excess = average / the phase's optimum "
        "(its budget) - 1; total coupled regret (against the phase-wise optimum) per seed: "
        + ", ".join(f"{t.final_coupled_regret:.4g}" for t in traces)
    )


def show_study(result: Any, table: str, as_json: bool) -> None:
    """What a study command prints: its JSON, or its table, its verdict and where it wrote."""
    if as_json:
        emit_json(result.to_dict())
        return
    click.echo(table)
    if result.verdict:
        click.echo(result.verdict)
    click.echo(
        f"table: {result.out / result.table}; figures: {result.out / 'figures'} "
        f"({result.seconds:.0f} s)"
    )


# what a run measured in a phase (in each run's phases[]; the top level has the targets)
PHASE_MEASURES = (
    "recovered_after",
    "coupled_regret",
    "delay",
    "power",
    "delay_excess",
    "power_excess",
    "multiplier",
    "policy_delay",
    "policy_power",
)


def learn_json(
    config: Any, system: QueueSystem, steps: int, traces: list[Any], schedule: Any
) -> dict[str, Any]:
    """``learn --json``: the learner, its settings, the system, the optimum and every run."""
    first = traces[0]
    out: dict[str, Any] = {
        "algorithm": config.algorithm,
        "settings": config.settings.as_dict(),
        "system": system.as_dict(),
        "steps": steps,
        "optimal_gain": first.optimal_gain,
        "optimal_policy": first.optimal_policy.tolist(),
        "runs": [t.summary() for t in traces],
    }
    if first.phases is not None:  # each phase's optimum (and target), not one phase's
        del out["optimal_gain"], out["optimal_policy"]
        out["phases"] = [{k: p[k] for k in p if k not in PHASE_MEASURES} for p in first.phases]
    if first.budget is not None:
        out["budget"] = first.budget
    if first.budget is not None and first.phases is None:
        out.update(
            {
                k: first.budget[k]
                for k in ("power_budget", "optimal_delay", "optimal_multiplier", "slack")
            }
        )
    if config.adapt is not None:
        out["adapt"] = config.adapt.as_dict()
    if schedule is not None:
        out["alpha_schedule"] = [list(p) for p in schedule]
    return out


def learn_report(
    algorithm: str, system: QueueSystem, mdp: Any, steps: int, traces: list[Any]
) -> None:
    """The text of ``learn``: per seed, where the run ended; the optimal and the learned
    policies side by side."""
    first, seeds = traces[0], len(traces)
    g = first.optimal_gain
    click.echo(
        f"{algorithm} on {system.label()}: {steps:,} steps x {seeds} seeds; optimal gain {g:.6f}"
    )
    click.echo(" seed  avg reward     regret    coupled   greedy gain  converged at  steps/s")
    for t in traces:
        conv = "-" if t.converged_at is None else f"{t.converged_at:,}"
        click.echo(
            f"{t.seed:>5}  {t.final_average_reward:10.5f}  {t.final_regret:9.4g}  "
            f"{t.final_coupled_regret:9.4g}  {t.greedy_gain[-1]:12.6f}  {conv:>12}  "
            f"{t.steps_per_second:8.3g}"
        )
    optimal = sum(t.converged_at is not None for t in traces)
    click.echo(
        f"final greedy policy optimal in {optimal}/{seeds} seeds; mean regret "
        f"{np.mean([t.final_regret for t in traces]):.6g} (t g* - sum r), mean coupled "
        f"regret {np.mean([t.final_coupled_regret for t in traces]):.6g} (against the "
        "optimal policy on the same arrivals)"
    )
    general = system.n_contexts > 1
    click.echo(("  q   h   z" if general else "  q") + "  optimal  learned (one column per seed)")
    for s in range(mdp.n_states):
        learned = " ".join(str(int(t.greedy[-1][s])) for t in traces)
        head = " ".join(f"{int(x):>3}" for x in system.state_parts(s)) if general else f"{s:>3}"
        click.echo(f"{head}  {int(first.optimal_policy[s]):>7}  {learned}")
