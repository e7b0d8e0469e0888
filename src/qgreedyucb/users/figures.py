"""Figures of many users: the cost per user against N, and the whole system's delay-power
curve under a power budget."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def cost_against_users(rows: list[dict[str, Any]], path: Path) -> list[Path]:
    """The cost per user (mean over seeds, with its interval) against N for every policy,
    with the relaxation bound dashed; a panel per capacity share and price."""
    from ..plots import new_figure, save

    rows = [r for r in rows if r["capacity"] is not None and r["power_budget_per_user"] is None]
    panels = sorted({(r["capacity_per_user"], r["lam"]) for r in rows})
    if not panels:
        return []
    fig = new_figure((5.2 * len(panels), 4.0))
    axes = np.atleast_1d(fig.subplots(1, len(panels), squeeze=False)[0])
    for ax, (share, lam) in zip(axes, panels, strict=True):
        here = [r for r in rows if (r["capacity_per_user"], r["lam"]) == (share, lam)]
        for policy in sorted({r["policy"] for r in here}):
            mine = sorted((r for r in here if r["policy"] == policy), key=lambda r: r["users"])
            x = [r["users"] for r in mine]
            y = np.array([r["cost_per_user"]["mean"] for r in mine])
            lo = np.array([r["cost_per_user"]["low"] for r in mine])
            hi = np.array([r["cost_per_user"]["high"] for r in mine])
            ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=policy)
        bound = sorted(
            {(r["users"], r["reference_per_user"]) for r in here if r["reference"] == "bound"}
        )
        if bound:
            ax.plot(*zip(*bound, strict=True), "k--", label="relaxation bound")
        ax.set_xscale("log")
        ax.set_xlabel("users N")
        ax.set_ylabel("cost per user a slot")
        ax.set_title(f"C_tot/N = {share:.3g}, lam = {lam:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return [save(axes[0], path)]


def system_curve(system: Any, points: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """The whole system's optimal delay-power curve (no capacity), per user: the least
    weighted delay and drop cost at every average power from the least to the most useful,
    by the exact decomposition."""
    from .exact import _constrained, _groups, _total

    groups = _groups(system)  # the users' curves once, for every budget
    least = _total(groups, [len(g.corners) - 1 for g in groups], "power")
    most = _total(groups, [0 if g.weight > 0 else len(g.corners) - 1 for g in groups], "power")
    budgets = np.linspace(least, most, points)
    costs = np.array([_constrained(system, groups, float(e)).cost for e in budgets])
    return budgets / system.n_users, costs / system.n_users


def delay_power_curve(experiment: Any, rows: list[dict[str, Any]], path: Path) -> list[Path]:
    """The exact delay-power curve of the whole system under the budget (the decomposition's
    D*(E), per user) with the simulated points of every policy under a budget."""
    from ..plots import new_axes, save

    budgeted = [r for r in experiment.runs if r.power_budget is not None and r.capacity is None]
    ax = new_axes()
    if budgeted:
        power, cost = system_curve(budgeted[0].system())
        ax.plot(power, cost, "k-", label="exact D*(E) / N (decomposition)")
    for policy in sorted({r["policy"] for r in rows if r["power_budget_per_user"] is not None}):
        mine = [r for r in rows if r["policy"] == policy and r["power_budget_per_user"] is not None]
        x = [r["power_per_user"] for r in mine]
        y = np.array([r["cost_per_user"]["mean"] for r in mine])
        lo = np.array([r["cost_per_user"]["low"] for r in mine])
        hi = np.array([r["cost_per_user"]["high"] for r in mine])
        err = [np.nan_to_num(y - lo), np.nan_to_num(hi - y)]
        ax.errorbar(x, y, yerr=err, marker="o", ls="none", capsize=3, label=f"{policy} (simulated)")
    ax.set_xlabel("average power per user")
    ax.set_ylabel("delay and drop cost per user a slot")
    ax.set_title("the whole system under a power budget")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if not math.isfinite(ax.get_xlim()[0]):
        return []
    return [save(ax, path)]
