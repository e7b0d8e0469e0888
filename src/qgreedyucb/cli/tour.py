"""``tour``: the first minute. The paper's system solved exactly, its trade-off curve drawn,
learned by Q-greedyUCB, and learned under a power budget, each against its exact optimum."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import click

from .options import WHOLE, json_option, parse_count
from .render import emit_json

# the paper's Section 5 system, and the budget of the getting-started page
PAPER: dict[str, Any] = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}
BUDGET = 6.0
SECTIONS = 4


def _say(i: int, what: str, enabled: bool) -> None:
    """One progress line on stderr a section (nothing on stdout, so --json stays one object)."""
    if enabled:
        click.echo(f"[{i}/{SECTIONS}] {what}", err=True)


def _exact(system: Any) -> dict[str, Any]:
    """The P2 optimum by policy iteration, and its structure."""
    from ..solve import policy_iteration
    from ..solve.structure import policy_structure

    mdp = system.mdp()
    sol = policy_iteration(mdp)
    shape = policy_structure(system, mdp, sol.greedy, solution=sol)
    return {
        "gain": sol.gain,
        "delay": sol.delay,
        "power": sol.power,
        "policy": [int(a) for a in sol.greedy],
        "monotone_in_q": bool(shape["monotone_in_queue"]["policy"]),
    }


def _curve(system: Any, out: Path) -> dict[str, Any]:
    """The optimal delay-power curve's corners, drawn to ``out/tradeoff.png`` (without the
    3,264 threshold policies' points, whose exact evaluation takes seconds: ``tradeoff
    --points --limit 4000 --plot`` draws them)."""
    from ..plots import save, tradeoff_plot
    from ..solve import tradeoff_curve

    vertices = tradeoff_curve(system.mdp())
    figure = save(tradeoff_plot(vertices, [], title=system.title()), out)
    return {
        "vertices": len(vertices),
        "power": [vertices[-1].power, vertices[0].power],
        "delay": [vertices[-1].cost, vertices[0].cost],
        "figure": str(figure),
    }


def _learned(system: Any, steps: int, seeds: int, budget: float | None) -> dict[str, Any]:
    """Q-greedyUCB over ``seeds`` (under ``budget``, its constrained form) against the exact
    optimum: the means over seeds of where the runs ended."""
    from ..learn import run_seeds
    from ..learn.constrained import BudgetSettings

    traces = run_seeds(
        system.mdp(),
        "qgreedyucb",
        steps=steps,
        seeds=range(seeds),
        budget=None if budget is None else BudgetSettings(power_budget=budget),
    )
    out: dict[str, Any] = {
        "steps": steps,
        "seeds": seeds,
        "optimal_gain": traces[0].optimal_gain,
        "average_reward": _mean(t.final_average_reward for t in traces),
        "greedy_gain": _mean(float(t.greedy_gain[-1]) for t in traces),
        "coupled_regret": _mean(t.final_coupled_regret for t in traces),
        "optimal_in": sum(t.converged_at is not None for t in traces),
        "steps_per_second": _mean(t.steps_per_second for t in traces),
    }
    if budget is not None:
        b = traces[0].budget
        assert b is not None
        out.update({k: b[k] for k in ("power_budget", "optimal_delay", "optimal_multiplier")})
        for key in ("delay", "power", "delay_excess", "power_excess", "multiplier"):
            out[key] = _mean(float(t.budget_columns()[key][-1]) for t in traces)
    return out


def _mean(values: Any) -> float:
    values = list(values)
    return math.fsum(values) / len(values)


def _report(tour: dict[str, Any]) -> str:
    """What ``tour`` prints for people."""
    e, c, q, b = tour["exact"], tour["curve"], tour["learned"], tour["budget"]
    lines = [
        "The paper's system: B=12, M=5, C=5, alpha=0.4, lam=1 (Zhao, Lee, Chen, Section 5).",
        f"1. Exact optimum (policy iteration): gain {e['gain']:.6f} (the paper prints -7.64), "
        f"delay {e['delay']:.4f}, power {e['power']:.4f}",
        f"   packets sent at q = 0..12: {','.join(map(str, e['policy']))}"
        + ("; monotone in the queue length" if e["monotone_in_q"] else ""),
        f"2. Trade-off curve: {c['vertices']} corners, power {c['power'][0]:.3f} to "
        f"{c['power'][1]:.3f}, delay {c['delay'][0]:.3f} to {c['delay'][1]:.3f}; "
        f"figure {c['figure']}",
        f"3. Q-greedyUCB, {q['steps']:.0e} steps x {q['seeds']} seeds: average reward "
        f"{q['average_reward']:.4f}; its greedy policy's exact gain {q['greedy_gain']:.6f} "
        f"(optimal in {q['optimal_in']}/{q['seeds']} seeds); coupled regret "
        f"{q['coupled_regret']:.3g}",
        f"4. Under the power budget E={b['power_budget']:g}: exact D*(E) = "
        f"{b['optimal_delay']:.4f}, lambda* = {b['optimal_multiplier']:.4f}; learned delay "
        f"{b['delay']:.4f} ({b['delay_excess']:+.2%}), power {b['power']:.4f} "
        f"({b['power_excess']:+.2%}), lambda_t {b['multiplier']:.4f}",
        f"Written: {tour['json']} and {c['figure']} ({tour['seconds']:.0f} s).",
        "Next: qgreedyucb reproduce --quick (the paper's Section 5, a few minutes); the "
        "getting-started guide takes these steps one by one.",
    ]
    return "\n".join(lines)


@click.command()
@click.option("--out", default="tour", show_default=True, type=click.Path(file_okay=False))
@click.option("--steps", default="1e6", show_default=True, help="Steps of each learning run.")
@click.option("--seeds", default=2, show_default=True, type=WHOLE, help="Seeds of each run.")
@click.option("--force", is_flag=True, help="Write into a folder the toolkit did not create.")
@click.option("--no-progress", is_flag=True, help="No progress lines.")
@json_option
def tour(out: str, steps: str, seeds: int, force: bool, no_progress: bool, as_json: bool) -> None:
    """The first minute: the paper's system solved, drawn and learned, against the optimum."""
    from ..experiments.store import claim_output
    from ..io import write_json_atomic
    from ..learn.runner import MAX_SEEDS
    from ..system import QueueSystem
    from .options import check_range

    n_steps = parse_count("steps", steps, 10**9)
    check_range("seeds", seeds, 1, MAX_SEEDS)
    system, start, show = QueueSystem(**PAPER), time.perf_counter(), not no_progress
    with claim_output(out, force=force, kind="tour") as root:
        _say(1, "the exact optimum, by policy iteration", show)
        result: dict[str, Any] = {"system": system.as_dict(), "exact": _exact(system)}
        _say(2, "the optimal delay-power trade-off curve", show)
        result["curve"] = _curve(system, root / "tradeoff.png")
        _say(
            3, f"Q-greedyUCB, {seeds} runs of {n_steps:.0e} steps (compiling on a first run)", show
        )
        result["learned"] = _learned(system, n_steps, seeds, None)
        _say(4, f"Q-greedyUCB under the power budget E={BUDGET:g}, {seeds} runs", show)
        result["budget"] = _learned(system, n_steps, seeds, BUDGET)
        result["json"] = str(root / "tour.json")
        result["seconds"] = time.perf_counter() - start
        write_json_atomic(root / "tour.json", result)
    if as_json:
        emit_json(result)
    else:
        click.echo(_report(result))
