"""Learning under a power budget: every constrained learner against the exact P1 optimum.

``qgreedyucb budget --full`` runs, on the paper's B=12, M=5, C=5, alpha=0.4 and the budgets
E = 6 and E = 7, every model-free learner under each multiplier rule (``queue``, ``dual``,
``pid``) and ``certainty`` (the P1 linear program of its estimate), 10 seeds of 10**7 steps,
and tabulates at the end of the runs:

- ``delay excess``: average delay / D*(E) - 1, mean [95% bootstrap interval] and the largest
  seed; ``power excess``: average power / E - 1, mean [interval] and the largest |seed|;
- the learned multiplier lambda_t (mean over seeds) against lambda*;
- the exact delay and power of the policies the runs end on; the speed;
- whether the targets hold: the best model-free rule within 2% of D*(E) in delay and 0.5% of
  E in power (no seed over 1%); ``certainty`` within 0.5% and 0.1%.

Results go to a resumable store (``OUT/results``); the table to ``budget.md``, ``.csv``,
``.json``; the figures (the delay-power plane with each learner's running path, and lambda_t
against t) to ``OUT/figures``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import QGreedyUCBError
from ..experiments.spec import parse_experiment
from ..experiments.store import load_results
from ..io import atomic_path, write_json_atomic, write_text_atomic
from ..learn.constrained import RULES
from ..system import QueueSystem
from .base import Study, StudyResult, interval_of, interval_text

SYSTEM: dict[str, Any] = {"buffer": 12, "batch": 5, "max_tx": 5, "alpha": 0.4, "lam": 1.0}
BUDGETS = (6.0, 7.0)
MODEL_FREE = ("qgreedyucb", "qlearning", "arl", "rlearning", "differential")
LEARNING_RULES = tuple(r for r in RULES if r != "fixed")
MODES = {"quick": {"steps": 10**6, "seeds": 3}, "full": {"steps": 10**7, "seeds": 10}}
# The targets: (delay, power, no seed's power over) as fractions of D*(E) and E.
MODEL_FREE_TARGET = (0.02, 0.005, 0.01)
CERTAINTY_TARGET = (0.005, 0.001, None)


def experiment(
    steps: int,
    seeds: int,
    learners: list[str] | None = None,
    rules: list[str] | None = None,
    budgets: tuple[float, ...] = BUDGETS,
    name: str = "budget",
) -> Any:
    """The budget study as one experiment: each model-free learner under each rule, and
    ``certainty``, at every budget."""
    names = [*MODEL_FREE, "certainty"] if learners is None else learners
    allowed = (*MODEL_FREE, "certainty")
    for n in names:
        if n not in allowed:
            raise QGreedyUCBError(
                f"learners: {n!r} is not in the budget study; allowed: " + ", ".join(allowed)
            )
    chosen_rules = list(LEARNING_RULES) if rules is None else rules
    for r in chosen_rules:
        if r not in LEARNING_RULES:
            raise QGreedyUCBError(f"rules: {r!r} unknown; allowed: " + ", ".join(LEARNING_RULES))
    tables: list[dict[str, Any]] = []
    for n in names:
        table: dict[str, Any] = {"name": n, "power_budget": list(budgets)}
        if n != "certainty":
            table["multiplier_rule"] = chosen_rules
        tables.append(table)
    return parse_experiment(
        {
            "name": name,
            "description": "learning under a power budget (problem P1)",
            "system": dict(SYSTEM),
            "algorithms": tables,
            "run": {"steps": steps, "seeds": seeds, "checkpoints_per_decade": 20},
        },
        name,
    )


def rule_column(runs: Any) -> list[str]:
    """Each run's multiplier rule ("LP" for certainty, which has none)."""
    return [
        "LP" if a == "certainty" else json.loads(s)["multiplier_rule"]
        for a, s in zip(runs["algorithm"], runs["settings"], strict=True)
    ]


# What the reproduction runs: the paper's learners and certainty, each under the default
# rule (the whole study, every rule, is ``qgreedyucb budget --full``).
REPORT_LEARNERS = ["qgreedyucb", "qlearning", "arl", "certainty"]


def claim_rows(rows: list[dict[str, Any]], learner: str = "qgreedyucb") -> list[dict[str, Any]]:
    """The rows of ``learner`` under the default rule, one per budget."""
    from ..learn.constrained import BudgetSettings

    rule = "LP" if learner == "certainty" else BudgetSettings(power_budget=1.0).multiplier_rule
    return [r for r in rows if r["learner"] == learner and r["rule"] == rule]


def table(runs: Any) -> list[dict[str, Any]]:
    """One row per (budget, learner, rule), in the study's order, with the target check."""
    runs = runs[runs["power_budget"].notna()].copy()
    runs["rule"] = rule_column(runs)
    rows = []
    for (E, algorithm, rule), g in runs.groupby(["power_budget", "algorithm", "rule"], sort=False):
        de = g["delay_excess"].to_numpy(float)
        pe = g["power_excess"].to_numpy(float)
        rows.append(
            {
                "power_budget": float(E),
                "learner": algorithm,
                "rule": rule,
                "seeds": len(g),
                "steps": int(g["steps"].min()),
                "optimal_delay": float(g["optimal_delay"].iloc[0]),
                "optimal_multiplier": float(g["optimal_multiplier"].iloc[0]),
                "delay_excess": {**interval_of(de), "worst": float(de[np.argmax(np.abs(de))])},
                "power_excess": {**interval_of(pe), "worst": float(pe[np.argmax(np.abs(pe))])},
                "multiplier": float(g["multiplier"].mean()),
                "policy_delay": float(g["policy_delay"].mean()),
                "policy_power": float(g["policy_power"].mean()),
                "steps_per_second": float(g["steps_per_second"].median()),
            }
        )
    order = {n: i for i, n in enumerate((*MODEL_FREE, "certainty"))}
    rule_order = {r: i for i, r in enumerate((*LEARNING_RULES, "LP"))}
    rows.sort(
        key=lambda r: (
            r["power_budget"],
            order.get(r["learner"], 99),
            rule_order.get(r["rule"], 99),
        )
    )
    for r in rows:
        r["meets"] = meets(r)
    return rows


def meets(row: dict[str, Any]) -> bool:
    """Whether a row meets its target (model-free or certainty, see the module text)."""
    delay, power, seed_power = (
        CERTAINTY_TARGET if row["learner"] == "certainty" else MODEL_FREE_TARGET
    )
    ok = abs(row["delay_excess"]["mean"]) <= delay and abs(row["power_excess"]["mean"]) <= power
    if seed_power is not None:
        ok = ok and abs(row["power_excess"]["worst"]) <= seed_power
    return bool(ok)


def best_rules(rows: list[dict[str, Any]]) -> dict[float, dict[str, Any]]:
    """Per budget, the model-free row with the least mean delay excess among those that
    meet the power target (or, if none does, with the least power excess)."""
    out = {}
    for E in dict.fromkeys(r["power_budget"] for r in rows):
        mine = [r for r in rows if r["power_budget"] == E and r["learner"] != "certainty"]
        if not mine:
            continue
        power_ok = [r for r in mine if abs(r["power_excess"]["mean"]) <= MODEL_FREE_TARGET[1]]
        pool = power_ok or mine
        key = (
            (lambda r: abs(r["delay_excess"]["mean"]))
            if power_ok
            else (lambda r: abs(r["power_excess"]["mean"]))
        )
        out[E] = min(pool, key=key)
    return out


def percent(cell: dict[str, float]) -> str:
    """An excess cell as signed percentages, ``+0.42% [+0.31%, +0.59%]``."""
    return interval_text(cell, "{:+.2%}")


HEADER = [
    "E",
    "learner",
    "rule",
    "delay excess [95% CI]",
    "worst seed",
    "power excess [95% CI]",
    "worst seed",
    "λ_t (λ*)",
    "policy delay, power",
    "M steps/s",
    "target",
]


def cells(rows: list[dict[str, Any]]) -> list[list[str]]:
    """The table's cells, one line per row."""
    return [
        [
            f"{r['power_budget']:g}",
            r["learner"],
            r["rule"],
            percent(r["delay_excess"]),
            f"{r['delay_excess']['worst']:+.2%}",
            percent(r["power_excess"]),
            f"{r['power_excess']['worst']:+.2%}",
            f"{r['multiplier']:.3f} ({r['optimal_multiplier']:.3f})",
            f"{r['policy_delay']:.3f}, {r['policy_power']:.3f}",
            f"{r['steps_per_second'] / 1e6:.3g}",
            "yes" if r["meets"] else "no",
        ]
        for r in rows
    ]


def to_markdown(rows: list[dict[str, Any]]) -> str:
    """The budget study's rows as its Markdown table."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(line) + " |" for line in cells(rows)]
    return "\n".join(lines) + "\n"


def verdict(rows: list[dict[str, Any]]) -> str:
    """One paragraph: does Q-greedyUCB learn under a power constraint, and which rule is
    best, in numbers."""
    parts = []
    for E, best in best_rules(rows).items():
        q = [r for r in rows if r["power_budget"] == E and r["learner"] == "qgreedyucb"]
        c = [r for r in rows if r["power_budget"] == E and r["learner"] == "certainty"]
        text = (
            f"E = {E:g} (D* = {best['optimal_delay']:.4f}, λ* = "
            f"{best['optimal_multiplier']:.4f}): the best model-free rule is "
            f"{best['learner']} with {best['rule']}, delay {percent(best['delay_excess'])} "
            f"and power {percent(best['power_excess'])} off the optimum "
            f"({'meets' if best['meets'] else 'misses'} the 2% / 0.5% target)"
        )
        if q:
            qb = min(q, key=lambda r: (not r["meets"], abs(r["delay_excess"]["mean"])))
            text += (
                f"; Q-greedyUCB's best rule is {qb['rule']} with delay "
                f"{percent(qb['delay_excess'])} and power {percent(qb['power_excess'])} "
                f"({'meets' if qb['meets'] else 'misses'} it)"
            )
        if c:
            text += (
                f"; certainty (LP on its estimate): delay {percent(c[0]['delay_excess'])}, "
                f"power {percent(c[0]['power_excess'])} "
                f"({'meets' if c[0]['meets'] else 'misses'} the 0.5% / 0.1% target)"
            )
        parts.append(text + ".")
    return " ".join(parts)


def figures(
    runs: Any,
    checkpoints: Any,
    out: Path,
    rule: str | None = None,
    rows: list[dict[str, Any]] | None = None,
) -> list[Path]:
    """The delay-power plane (exact curve, targets, the learners' running paths, mean over
    seeds) and lambda_t against t with lambda* marked; ``rule``: draw the model-free
    learners under this rule only (default: each learner's best)."""
    runs = runs[runs["power_budget"].notna()].copy()
    if not len(runs):
        return []
    runs["rule"] = rule_column(runs)
    if rows is None:
        rows = table(runs)
    keep = _drawn(rows, rule)
    learners = list(dict.fromkeys(r["learner"] for r in rows))
    palette = ["C0", "C1", "C2", "C4", "C5", "C6", "C8", "C9"]  # C3 is the exact curve's
    colour = {n: palette[i % len(palette)] for i, n in enumerate(learners)}
    return [
        *_delay_power_figure(runs, checkpoints, out, rows, keep, colour),
        *_multiplier_figure(runs, checkpoints, out, rows, keep, colour),
    ]


def _drawn(rows: list[dict[str, Any]], rule: str | None) -> set[tuple[float, str, str]]:
    """(budget, learner, rule) drawn: each learner's best rule per budget (the one meeting
    the targets with the least delay excess), or ``rule`` where the learner has it."""
    keep: set[tuple[float, str, str]] = set()
    for E in dict.fromkeys(r["power_budget"] for r in rows):
        for learner in dict.fromkeys(r["learner"] for r in rows):
            mine = [r for r in rows if r["power_budget"] == E and r["learner"] == learner]
            if rule is not None and learner != "certainty":
                mine = [r for r in mine if r["rule"] == rule] or mine
            if mine:
                pick = min(mine, key=lambda r: (not r["meets"], abs(r["delay_excess"]["mean"])))
                keep.add((E, learner, pick["rule"]))
    return keep


def _delay_power_figure(
    runs: Any,
    checkpoints: Any,
    out: Path,
    rows: list[dict[str, Any]],
    keep: set[tuple[float, str, str]],
    colour: dict[str, str],
) -> list[Path]:
    """The delay-power plane: the exact curve, each budget's optimum, the learners' paths."""
    from .. import plots
    from ..solve import tradeoff_curve

    system = QueueSystem(**SYSTEM)
    ax = plots.new_axes((7.0, 5.0))
    plots.tradeoff_plot(
        tradeoff_curve(system.mdp()),
        ax=ax,
        title=f"{system.title()}: learning under a power budget",
    )
    for (E, learner, r), g in runs.groupby(["power_budget", "algorithm", "rule"], sort=False):
        if (E, learner, r) not in keep:
            continue
        cp = checkpoints[checkpoints["id"].isin(g["id"]) & (checkpoints["t"] >= 1000)]
        mean = cp.groupby("t")[["power", "delay"]].mean()
        label = f"{learner} ({r})" if E == min(BUDGETS) else None
        ax.plot(
            mean["power"], mean["delay"], "-", color=colour[learner], lw=1, alpha=0.8, label=label
        )
        ax.plot(mean["power"].iloc[-1:], mean["delay"].iloc[-1:], "o", ms=4, color=colour[learner])
    first = rows[0]["learner"]
    for r in rows:
        if r["learner"] == first:
            ax.plot([r["power_budget"]], [r["optimal_delay"]], "*", ms=14, color="k", zorder=5)
            ax.annotate(
                f"E={r['power_budget']:g}, D*={r['optimal_delay']:.3f}",
                (r["power_budget"], r["optimal_delay"]),
                textcoords="offset points",
                xytext=(6, 6),
                fontsize=8,
            )
    ax.set_xlim(min(BUDGETS) - 1.0, max(BUDGETS) + 1.0)
    ax.set_ylim(1.0, 2.6)
    ax.legend(fontsize=7, loc="upper right")
    return plots.save_figure(ax, out / "budget_delay_power")


def _multiplier_figure(
    runs: Any,
    checkpoints: Any,
    out: Path,
    rows: list[dict[str, Any]],
    keep: set[tuple[float, str, str]],
    colour: dict[str, str],
) -> list[Path]:
    """lambda_t against t (mean over seeds), one panel a budget, lambda* marked."""
    from .. import plots

    budgets = sorted({r["power_budget"] for r in rows})
    fig = plots.new_figure((4.0 * len(budgets), 3.8))
    axes = fig.subplots(1, len(budgets), squeeze=False)[0]
    for ax_e, E in zip(axes, budgets, strict=True):
        lam_star = next(r["optimal_multiplier"] for r in rows if r["power_budget"] == E)
        for (E_, learner, r), g in runs.groupby(["power_budget", "algorithm", "rule"], sort=False):
            if E_ != E or (E_, learner, r) not in keep:
                continue
            cp = checkpoints[checkpoints["id"].isin(g["id"])]
            mean = cp.groupby("t")["multiplier"].mean()
            ax_e.plot(
                mean.index, mean.to_numpy(), color=colour[learner], lw=1, label=f"{learner} ({r})"
            )
        ax_e.axhline(lam_star, color="k", lw=1, ls=":", label=f"λ* = {lam_star:.3f}")
        ax_e.set_xscale("log")
        ax_e.set_ylim(0.0, 3.0 * lam_star)
        ax_e.set_xlabel("time slot t")
        ax_e.set_title(f"E = {E:g}")
        ax_e.grid(alpha=0.3)
    axes[0].set_ylabel("multiplier λ_t (mean over seeds)")
    axes[-1].legend(fontsize=7, loc="upper left")
    return plots.save_figure(axes[0], out / "budget_multiplier")


def write_budget(
    out: Path, results: Path, exp: Any, figure_dir: Path | None = None
) -> tuple[list[dict[str, Any]], list[Path]]:
    """The table (``budget.md``, ``.csv``, ``.json`` in ``out``) and figures of the runs of
    ``exp`` found in ``results``."""
    import pandas as pd

    runs, checkpoints = load_results(results, ids=[r.id for r in exp.runs])
    rows = table(runs)
    steps, seeds = rows[0]["steps"], rows[0]["seeds"]
    text = (
        "# Learning under a power budget\n\n"
        f"{QueueSystem(**SYSTEM).title()}; {steps:.0e} steps, {seeds} seeds; excess = "
        "average / optimum − 1 at the end of the runs, mean [95% bootstrap interval over "
        "seeds]; the optimum D*(E), λ* from the P1 linear program.\n\n"
        + to_markdown(rows)
        + "\n"
        + verdict(rows)
        + "\n"
    )
    write_text_atomic(out / "budget.md", text)
    write_json_atomic(
        out / "budget.json",
        {"steps": steps, "seeds": seeds, "rows": rows, "verdict": verdict(rows)},
    )
    with atomic_path(out / "budget.csv") as tmp:
        pd.json_normalize(rows).to_csv(tmp, index=False)
    written = figures(runs, checkpoints, figure_dir or out / "figures", rows=rows)
    return rows, written


class BudgetStudy(Study):
    """Every constrained learner under a power budget against the exact P1 optimum."""

    name = "budget"
    modes = MODES
    choices = ("learners", "rules")

    def plan(
        self, mode: str, *, steps: int | None = None, seeds: int | None = None, **choices: Any
    ) -> list[Any]:
        """learners, rules: subsets of the model-free learners and ``certainty``, and of the
        multiplier rules."""
        learners, rules = self.chosen(choices).values()
        sizes = self.mode(mode)
        return [
            experiment(
                sizes["steps"] if steps is None else steps,
                sizes["seeds"] if seeds is None else seeds,
                learners,
                rules,
            )
        ]

    def write(
        self, out: Path, results: Path, experiments: list[Any], figure_dir: Path | None = None
    ) -> tuple[list[dict[str, Any]], list[Path]]:
        return write_budget(out, results, experiments[0], figure_dir)

    def to_markdown(self, rows: list[dict[str, Any]]) -> str:
        return to_markdown(rows)

    def verdict(self, rows: list[dict[str, Any]]) -> str | None:
        return verdict(rows)


STUDY = BudgetStudy()


def run_budget(out: str | Path = "budget", **kwargs: Any) -> StudyResult:
    """Run the budget study into ``out`` (resumable) and write its table and figures
    (:meth:`.Study.run`: ``mode`` ``"quick"``, 10**6 steps and 3 seeds, or ``"full"``, 10**7
    and 10; ``steps``, ``seeds`` override them; ``learners``, ``rules`` narrow them)."""
    return STUDY.run(out, **kwargs)
