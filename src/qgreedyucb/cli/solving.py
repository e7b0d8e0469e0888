"""The exact answers: ``solve`` and ``tradeoff``."""

from __future__ import annotations

import math
from typing import Any

import click

from ..errors import QGreedyUCBError
from ..solve import METHODS
from ..system import QueueSystem
from .options import check_figure_path, json_option, system_options
from .render import emit_json, policy_table


@click.command()
@system_options
@click.option(
    "--power-budget",
    type=float,
    default=None,
    help="Solve P1: least delay with average power <= this budget.",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="pi",
    show_default=True,
    help="Solver for P2 (P1 always uses the LP). Every answer is checked; an LP "
    "answer that fails is replaced by policy iteration (P2) or the trade-off "
    "curve (P1), with a warning.",
)
@json_option
def solve(system: QueueSystem, power_budget: float | None, method: str, as_json: bool) -> None:
    """The exact optimal scheduler (problem P2, or P1 with --power-budget)."""
    from ..solve import solve as solve_mdp
    from ..solve.structure import policy_structure, structure_text

    if power_budget is not None:
        from ..learn.constrained import check_lam_unused

        check_lam_unused(system.lam)
    mdp = system.mdp()
    sol = solve_mdp(mdp, method=method, power_budget=power_budget)
    method_used = sol.method  # the method that answered (the LP's may be set aside)
    # P2 answers of PI and of the LP (completed by PI) solve the optimality equation
    certified = power_budget is None and method_used in ("pi", "lp")
    structure = policy_structure(
        system, mdp, sol.greedy, lam=sol.multiplier, solution=sol if certified else None
    )
    if as_json:
        out: dict[str, Any] = {"system": system.as_dict(), "power_budget": power_budget}
        out.update(sol.to_dict())
        out["method"] = method_used
        out["structure"] = structure
        emit_json(out)
        return
    problem = (
        f"P1 (least delay, power budget {power_budget:g})"
        if power_budget is not None
        else f"P2 (lam = {system.lam:g})"
    )
    click.echo(f"system {system.label()}: {problem}, method {method_used}")
    click.echo(
        f"gain  {sol.gain:.6f}   delay {sol.delay:.6f}   power {sol.power:.6f}"
        + (f"   drops {sol.drops:.6f}" if system.overflow != "error" else "")
    )
    if sol.multiplier is not None:
        click.echo(f"multiplier lambda* {sol.multiplier:.6f}")
    click.echo(policy_table(sol.policy, system=system))
    click.echo(structure_text(structure))


@click.command()
@system_options
@click.option(
    "--plot",
    "plot_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Draw the delay-power plane (paper Fig. 2) to this file (.png, .svg, .pdf).",
)
@click.option(
    "--points/--no-points",
    default=None,
    help="List every threshold policy's point [default: when there are at most --limit of them].",
)
@click.option(
    "--limit",
    type=click.IntRange(min=0),
    default=2000,
    show_default=True,
    help="Most threshold policies to enumerate for the points.",
)
@json_option
def tradeoff(
    system: QueueSystem, plot_file: str | None, points: bool | None, limit: int, as_json: bool
) -> None:
    """The optimal delay-power trade-off curve (and the threshold policies' points)."""
    from ..solve import count_threshold_policies, threshold_policies, tradeoff_curve

    _check_curve_options(system)
    if plot_file:
        check_figure_path(plot_file)
    mdp = system.mdp()
    if system.n_contexts > 1:  # a policy per channel and arrival state: no single threshold
        _check_curve_options(system, points)
        points = False
    count = count_threshold_policies(mdp) if system.n_contexts == 1 else 0
    if points and count > limit:
        raise QGreedyUCBError(
            f"--points: this system has {count} threshold policies, more "
            f"than --limit={limit}; raise --limit or drop --points"
        )
    vertices = tradeoff_curve(mdp)
    listed = (
        threshold_policies(mdp, limit=limit)
        if (points or (points is None and count <= limit))
        else []
    )
    if plot_file:
        from ..plots import save, tradeoff_plot

        save(tradeoff_plot(vertices, listed, title=system.title()), plot_file)
    if as_json:
        emit_json(
            {
                "system": system.as_dict(),
                "vertices": [v.to_dict() for v in vertices],
                "threshold_policies": count,
                "points": [p.to_dict() for p in listed],
                "plot": plot_file,
            }
        )
        return
    click.echo(
        f"system {system.label()}: {len(vertices)} vertices on the optimal curve"
        + ("" if system.n_contexts > 1 else f", {count} threshold policies")
        + ("" if listed or not count else " (not listed: use --points)")
    )
    click.echo("   power      delay   lam range            policy")
    for v in vertices:
        hi = "inf" if math.isinf(v.lam_max) else f"{v.lam_max:.4f}"
        click.echo(
            f"{v.power:8.4f}  {v.cost:9.4f}   [{v.lam_min:.4f}, {hi:>7}]   "
            + ",".join(map(str, v.policy))
        )
    if plot_file:
        click.echo(f"plot written to {plot_file}")


def _check_curve_options(system: QueueSystem, points: bool | None = None) -> None:
    """Refuse what has no effect on the trade-off curve: ``--lam`` (the curve holds the
    optimum of every lam) and ``--points`` on a general system (no threshold policies)."""
    if system.lam != 1.0:
        raise QGreedyUCBError(
            f"lam={system.lam!r}: has no effect on the trade-off curve, which holds the "
            "optimum of every lam (each vertex's range of lam is listed); drop --lam"
        )
    if points:
        raise QGreedyUCBError(
            "--points: threshold policies (nondecreasing in the queue length) are listed for "
            "a fixed channel and one arrival state; drop --points"
        )
